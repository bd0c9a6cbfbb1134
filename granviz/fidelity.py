"""``auto`` fidelity: the cheapest measured settings that meet an accuracy on V-bar.

The table this module reads is chart 1 of ``granviz bench --out DIR``
(:mod:`granviz.bench.charts`): for each measured setting of the simulation
(hydrodynamic level, Ewald tolerance, fast-path table spacing, lubrication
cut-off, interval between hydrodynamic updates, time step) its cost and its
error on V-bar in paper run (b) (N = 30, 6 x 2 x 80, St' = 10), against the
reference (Stokesian dynamics with a tight-tolerance Ewald sum and the
largest lubrication cut-off the core supports; see the table's
``"reference"`` entry).

- V-bar error of a setting: paired short windows. From the same states of a
  reference trajectory, the setting and the reference each run a window
  (settle, then measure); the relative difference of the window-mean V-bar,
  averaged over the windows. Its bound is ``|mean| + 2 SE`` (SE across
  windows); this bound is what an accuracy is compared with.
- Cost: wall microseconds per 0.05 a/U0 of simulated time (= per step at
  dt = 0.05), single-threaded, each block timed right after a yardstick
  block (the default SD run) so that load from other jobs cancels, plus
  the one-off setup (table build) spread over a run of 6000 a/U0.

The table ships as package data (``granviz/fidelity_table.json``), a copy
of the committed ``assets/bench/fidelity.json``; to refresh it, run
``granviz bench --out assets/bench`` and copy that file over.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources

__all__ = ["FidelityChoice", "choose_settings", "load_table", "cheapest_row", "KNOBS",
           "DEFAULT_ACCURACY"]

#: SimParams fields the choice sets (every row of the table gives all of them).
KNOBS = ("hydro", "tol", "table_spacing", "r_lub", "hydro_every", "hydro_move", "dt")

#: Relative accuracy on V-bar requested by default (the issue: 1 %).
DEFAULT_ACCURACY = 0.01

_TABLE_FILE = "fidelity_table.json"
_SCHEMA = "granviz.fidelity/1"


@dataclass(frozen=True)
class FidelityChoice:
    """The settings :func:`choose_settings` picked, and why.

    Attributes
    ----------
    overrides : dict
        SimParams fields to set: every name in :data:`KNOBS`.
    label : str
        The table row's name, e.g. ``"sd r_lub=8 dt=0.3"``.
    accuracy : float
        The requested relative accuracy on V-bar.
    predicted_error : float
        Bound on the relative V-bar error of these settings, ``|mean| + 2 SE``,
        measured in run (b).
    predicted_error_mean, predicted_error_se : float
        The measured mean relative error (signed) and its standard error.
    predicted_cost_us : float
        Wall microseconds per 0.05 a/U0 simulated, for the scene (scaled
        from N = 30 with the measured exponent when the scene's N differs).
    speedup_vs_reference : float
        Cost of the reference settings over the cost of these.
    explanation : str
        One line for the dashboard.
    params : SimParams or None
        The scene with the overrides applied (None without a scene).
    """

    overrides: dict
    label: str
    accuracy: float
    predicted_error: float
    predicted_error_mean: float
    predicted_error_se: float
    predicted_cost_us: float
    speedup_vs_reference: float
    explanation: str
    params: object = field(default=None, compare=False)

    def to_dict(self):
        """Plain JSON-able dict (``params`` as its own ``to_dict()``)."""
        d = {k: getattr(self, k) for k in ("label", "accuracy", "predicted_error",
                                           "predicted_error_mean", "predicted_error_se",
                                           "predicted_cost_us", "speedup_vs_reference",
                                           "explanation")}
        d["overrides"] = dict(self.overrides)
        d["params"] = self.params.to_dict() if self.params is not None else None
        return d


def load_table(table=None):
    """The measured table as a dict (see the module docstring).

    Parameters
    ----------
    table : None, str, path-like or dict
        None: the packaged ``granviz/fidelity_table.json``; a path: that
        JSON file (e.g. a fresh ``DIR/fidelity.json`` from the bench); a
        dict: used as it is.

    Raises
    ------
    ValueError
        If the table has the wrong schema or no rows.
    """
    if table is None:
        text = resources.files("granviz").joinpath(_TABLE_FILE).read_text(encoding="utf-8")
        data = json.loads(text)
    elif isinstance(table, dict):
        data = table
    else:
        with open(table, encoding="utf-8") as fh:
            data = json.load(fh)
    if data.get("schema") != _SCHEMA:
        raise ValueError(f"table: expected schema {_SCHEMA!r}, got {data.get('schema')!r}")
    rows = data.get("rows")
    if not rows:
        raise ValueError("table: no measured rows")
    return data


def _finite_positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def cheapest_row(rows, accuracy):
    """The cheapest row whose V-bar error bound is within ``accuracy``.

    Ties in cost (the Ewald tolerance and table spacing do not change the
    per-step work) go to the smaller error. Returns None if no row meets it.

    Parameters
    ----------
    rows : list of dict
        Table rows with "cost_us" and "vbar_err_bound".
    accuracy : float
        Relative accuracy on V-bar.
    """
    ok = [r for r in rows
          if math.isfinite(r["vbar_err_bound"]) and r["vbar_err_bound"] <= accuracy
          and math.isfinite(r["cost_us"])]
    if not ok:
        return None
    return min(ok, key=lambda r: (r["cost_us"], r["vbar_err_bound"]))


def _scene_params(scene):
    from sim import SimParams

    if scene is None:
        return None
    if isinstance(scene, SimParams):
        return scene
    if isinstance(scene, str):
        return SimParams.preset(scene)
    if isinstance(scene, dict):
        d = dict(scene)
        if "box" in d:
            d["box"] = tuple(d["box"])
        return SimParams(**d)
    raise ValueError(f"scene must be None, a SimParams, a preset name or a dict of SimParams "
                     f"fields, got {type(scene).__name__}")


def choose_settings(accuracy=DEFAULT_ACCURACY, scene=None, table=None):
    """Cheapest measured settings meeting ``accuracy`` on V-bar (the ``auto`` fidelity).

    Parameters
    ----------
    accuracy : float, optional
        Requested relative accuracy on V-bar (default 0.01 = 1 %), > 0.
    scene : SimParams, str, dict or None, optional
        The scene the settings are for: a SimParams, a preset name ("a" ..
        "e") or a dict of SimParams fields. Its other fields (St', N, box,
        wall, seed) are kept and the chosen overrides applied
        (``FidelityChoice.params``). The errors were measured in run (b);
        the explanation says when the scene differs from it, and the cost is
        scaled with N by the measured exponent.
    table : None, path or dict, optional
        Measured table (default: the packaged one); see :func:`load_table`.

    Returns
    -------
    FidelityChoice

    Raises
    ------
    ValueError
        If ``accuracy`` is not a positive finite number, or no measured
        setting reaches it (the message gives the best measured accuracy).
    """
    try:
        acc = float(accuracy)
    except (TypeError, ValueError):
        raise ValueError(f"accuracy must be a number, got {accuracy!r}") from None
    if not _finite_positive(acc):
        raise ValueError(f"accuracy must be a positive finite relative error "
                         f"(0.01 = 1 %), got {accuracy!r}")
    data = load_table(table)
    rows = data["rows"]
    row = cheapest_row(rows, acc)
    if row is None:
        best = min(rows, key=lambda r: r["vbar_err_bound"])
        raise ValueError(
            f"accuracy {acc:g} on V-bar is beyond every measured setting: the best is "
            f"{best['vbar_err_bound']:.2g} ({best['label']}); ask for at least that")
    ref = next((r for r in rows if r.get("group") == "reference"), None)
    scene_p = _scene_params(scene)
    measured = data.get("measured_on", {})
    cost = float(row["cost_us"])
    ref_cost = float(ref["cost_us"]) if ref else float("nan")
    notes = []
    if scene_p is not None:
        n0 = int(measured.get("n", 30))
        expo = data.get("cost_exponent_n", {}).get(row["overrides"]["hydro"])
        if scene_p.n != n0 and expo is not None:
            scale = (scene_p.n / n0) ** float(expo)
            cost *= scale
            ref_cost *= (scene_p.n / n0) ** float(data["cost_exponent_n"].get("sd", expo))
        differs = [k for k, v in (("N", scene_p.n != n0),
                                  ("St'", scene_p.st != float(measured.get("st", 10.0))),
                                  ("box", list(scene_p.box) != list(measured.get("box",
                                                                                scene_p.box))),
                                  ("wall", bool(scene_p.wall)))
                   if v]
        if differs:
            notes.append(f"errors measured in run (b); this scene differs in {', '.join(differs)}")
    speedup = ref_cost / cost if cost > 0 else float("nan")
    ov = {k: row["overrides"][k] for k in KNOBS}
    expl = (f"auto ({acc:.3g} on V-bar): {row['label']} - predicted V-bar error "
            f"<= {row['vbar_err_bound']:.2%}, {cost:.0f} us per 0.05 a/U0, "
            f"{speedup:.1f}x cheaper than the reference")
    if notes:
        expl += " (" + "; ".join(notes) + ")"
    params = scene_p.replace(**ov) if scene_p is not None else None
    return FidelityChoice(overrides=ov, label=row["label"], accuracy=acc,
                          predicted_error=float(row["vbar_err_bound"]),
                          predicted_error_mean=float(row["vbar_err"]),
                          predicted_error_se=float(row["vbar_err_se"]),
                          predicted_cost_us=cost, speedup_vs_reference=speedup,
                          explanation=expl, params=params)
