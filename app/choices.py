"""What a person can choose in the dashboard, and the URL arguments that choose it.

No Panel here: the menus' entries and how a choice becomes the
:class:`sim.SimParams` of a run, testable without a server.

- the presets: one menu entry per run of ``sim.PRESETS`` (Table I of
  Ichiki 1995, then run (b) in longer pipes), labelled from its own St', N
  and, for a long pipe, Lz (:func:`preset_labels`);
- the largest N of the N slider in a cell (:func:`n_max`) and the
  kymograph window a new run starts with (:func:`default_window`);
- St' on a 1-2-5 log grid with 0 and inf at the ends (:data:`ST_GRID`);
- the hydrodynamics menu: ``sim.HYDRO_LEVELS`` plus hooks that choose the
  settings for the user (:data:`HYDRO_CHOICES`; ``auto``, the default, is
  the cheapest measured setting within 1 % on V-bar, from
  :func:`granviz.fidelity.choose_settings`);
- the contact stepping (:data:`CONTACT_CHOICES`: ``sim.CONTACT_MODES``);
- the kymograph window and the speed limit (:data:`WINDOWS`, :data:`SPEEDS`);
- URL query arguments of the first run (:func:`params_from_args`) and of the
  view (:func:`view_from_args`), e.g. ``/?preset=d&hydro=rpy``: ``preset``,
  ``st``, ``n``, ``hydro``, ``wall``, ``seed``, ``paused``, ``speed``
  (a/U0 per s), ``color`` (speed|density), ``window`` (a/U0, or ``all``),
  ``run`` (a run file on the server to replay at once), ``replay_t`` (the
  replay's first time, a/U0; default its end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import sim
from sim import SimParams
from sim.params import RESTITUTION_RULES

__all__ = ["ST_GRID", "HYDRO_CHOICES", "DEFAULT_HYDRO_CHOICE", "CONTACT_CHOICES", "WINDOWS",
           "SPEEDS", "CUSTOM", "preset_labels", "preset_of", "preset_box", "st_label",
           "nearest_st", "settings_label", "hydro_options", "resolve_hydro", "url_arg",
           "params_from_args", "ViewChoices", "view_from_args", "n_max", "default_window",
           "RESTITUTION_CHOICES"]

#: St' choices of the slider: 0, a 1-2-5 log grid from 0.1 to 1000, inf.
ST_GRID = [0.0] + [m * 10.0 ** e for e in range(-1, 3) for m in (1, 2, 5)] + [1000.0, math.inf]

#: The preset menu's entry for settings that are no paper run.
CUSTOM = "custom"

#: Extra entries of the hydrodynamics menu beside ``sim.HYDRO_LEVELS``:
#: name -> function(SimParams) -> SimParams of the run to start; the
#: readouts then show the level actually run.
HYDRO_CHOICES = {}

#: The menu entry a new session starts with when the URL names no level.
DEFAULT_HYDRO_CHOICE = "auto"

#: Contact menu, label -> ``SimParams.contact`` (one entry per ``sim.CONTACT_MODES``):
#: the exact event-driven contacts, or the stepping of the paper's own code
#: (overlap allowed, :mod:`sim.overlap`).
CONTACT_CHOICES = {"exact (no overlap)": "exact", "paper's stepping (overlaps)": "paper"}

#: Kymograph windows, label -> a/U0 (None: the whole run in memory).
WINDOWS = {"150 a/U0": 150.0, "300 a/U0": 300.0, "1000 a/U0": 1000.0,
           "3000 a/U0": 3000.0, "whole run": None}
#: The window a new tab shows, a/U0 (in the paper's 80-a cell; see :func:`default_window`).
DEFAULT_WINDOW = 1000.0
#: The window of a pipe longer than 80 a, a/U0: z is drawn at full length
#: on the same height, so a cluster's track (V_c ~ 0.1 U0) would lie almost
#: flat in 1000 a/U0; 3000 a/U0 keeps it at 35-45 degrees at Lz = 320-1280.
LONG_PIPE_WINDOW = 3000.0
#: Largest N of the N slider per a of pipe: twice the paper's density
#: (N = 0.375 Lz), i.e. 60 in the 80-a cell.
N_MAX_PER_A = 0.75
#: The restitution menu: ``sim`` contact rules (``SimParams.restitution``).
RESTITUTION_CHOICES = list(RESTITUTION_RULES)
#: Speed limits, label -> a/U0 per wall second (None: as fast as possible).
SPEEDS = {"as fast as possible": None, "300 a/U0 per s": 300.0, "100 a/U0 per s": 100.0,
          "30 a/U0 per s": 30.0, "10 a/U0 per s": 10.0}


def _auto_fidelity(params, accuracy=0.01):
    """``auto``: the cheapest measured settings within 1 % on V-bar.

    :func:`granviz.fidelity.choose_settings` picks them from the measured
    speed-accuracy table; the scene's own St', N, wall and seed are kept.
    """
    from granviz.fidelity import choose_settings
    return choose_settings(accuracy, scene=params).params


HYDRO_CHOICES["auto"] = _auto_fidelity


def st_label(st):
    """St' as the slider and readouts show it ("∞" for inf)."""
    return "∞" if math.isinf(st) else f"{st:g}"


def preset_box(name):
    """The cell (Lx, Ly, Lz) of preset ``name``: its own, or ``SimParams``' default."""
    return tuple(float(b) for b in sim.PRESETS[name].get("box", SimParams().box))


def preset_labels():
    """Menu label -> preset name, one per ``sim.PRESETS`` entry, then ``custom``.

    Shortest pipe first, by name within one length. A preset outside the
    default cell is named after the paper run whose St' it takes (its name
    without the trailing digits) and its Lz and N; the label stays short
    enough for the sidebar. E.g. ``"(b) St' = 10, N = 30": "b"``,
    ``"(b) in Lz = 1280, N = 480": "b1280"``.
    """
    lz0 = SimParams().box[2]
    out = {}
    for k in sorted(sim.PRESETS, key=lambda k: (preset_box(k)[2], k)):
        p, lz = sim.PRESETS[k], preset_box(k)[2]
        if lz == lz0:
            label = f"({k}) St' = {st_label(p['st']).replace('∞', 'inf')}, N = {p['n']}"
        else:
            label = f"({k.rstrip('0123456789') or k}) in Lz = {lz:g}, N = {p['n']}"
        out[label] = k
    out[CUSTOM] = CUSTOM
    return out


def preset_of(st, n, box=None):
    """The menu label of the preset with this St', N and cell (default cell: None), or ``custom``."""
    box = SimParams().box if box is None else tuple(float(b) for b in box)
    return next((label for label, k in preset_labels().items()
                 if k != CUSTOM and sim.PRESETS[k]["st"] == st and sim.PRESETS[k]["n"] == n
                 and preset_box(k) == box), CUSTOM)


def n_max(box):
    """Largest N of the N slider in the cell ``box``: :data:`N_MAX_PER_A` per a of Lz (>= 1)."""
    return max(1, round(N_MAX_PER_A * float(box[2])))


def default_window(lz):
    """Kymograph window a new run in a pipe of height ``lz`` (a) starts with, a/U0."""
    return DEFAULT_WINDOW if float(lz) <= 80.0 else LONG_PIPE_WINDOW


def nearest_st(st):
    """The slider value nearest to ``st`` (in log St', 0 and inf exact)."""
    if st == 0 or math.isinf(st):
        return float(st)
    inner = np.array(ST_GRID[1:-1])
    return float(inner[np.argmin(np.abs(np.log(inner) - math.log(st)))])


def settings_label(params):
    """The settings a run's hydrodynamics actually uses, in a few words.

    E.g. "r_lub 8, every 2, dt 0.3": lubrication cut-off (sd), terminal
    velocities refreshed every k steps (when k > 1), time step; and
    "paper's stepping" when contacts step as in the paper's own code.
    """
    parts = []
    if params.hydro == "sd":
        parts.append(f"r_lub {params.r_lub:g}")
    if params.hydro != "none" and params.hydro_every > 1:
        parts.append(f"every {params.hydro_every}")
    parts.append(f"dt {params.dt:g}")
    if params.contact == "paper":
        parts.append("paper's stepping")
    return ", ".join(parts)


def hydro_options():
    """Entries of the hydrodynamics menu: ``sim.HYDRO_LEVELS``, then :data:`HYDRO_CHOICES`."""
    levels = list(sim.HYDRO_LEVELS)
    return levels + [k for k in HYDRO_CHOICES if k not in levels]


def resolve_hydro(params, choice):
    """The parameters to run for menu entry ``choice`` (a level or a hook)."""
    if choice in HYDRO_CHOICES and choice not in sim.HYDRO_LEVELS:
        return HYDRO_CHOICES[choice](params)
    return params.replace(hydro=choice)


def _default_hydro_choice(fallback=None):
    return DEFAULT_HYDRO_CHOICE if DEFAULT_HYDRO_CHOICE in HYDRO_CHOICES else fallback


def url_arg(args, name, default=None):
    """URL argument ``name`` as one string (the last if repeated), or ``default``."""
    v = args.get(name)
    if v is None:
        return default
    if isinstance(v, (list, tuple)):
        v = v[-1] if v else None
    if isinstance(v, bytes):
        v = v.decode()
    return default if v is None else v


def params_from_args(args, base=None):
    """First run's :class:`sim.SimParams` from URL arguments (``args``: name -> str).

    ``preset`` (a name of ``sim.PRESETS``) sets St', N and the cell; ``st``,
    ``n``, ``hydro``, ``wall``, ``seed``, ``restitution`` override. Raises ValueError naming the argument on bad input.
    """
    base = SimParams.preset("b") if base is None else base
    kw = {}
    preset = url_arg(args, "preset")
    if preset is not None:
        if preset not in sim.PRESETS:
            raise ValueError(f"preset must be one of {sorted(sim.PRESETS)}, got {preset!r}")
        kw.update(sim.PRESETS[preset])
    for name, conv in (("st", float), ("n", int), ("seed", int)):
        v = url_arg(args, name)
        if v is not None:
            try:
                kw[name] = conv(v)
            except ValueError:
                raise ValueError(f"URL argument {name}={v!r} is not a number") from None
    hydro = url_arg(args, "hydro", _default_hydro_choice())
    if hydro is not None and hydro not in HYDRO_CHOICES:
        kw["hydro"] = hydro
    wall = url_arg(args, "wall")
    if wall is not None:
        kw["wall"] = wall.lower() in ("1", "true", "yes", "on")
    rule = url_arg(args, "restitution")
    if rule is not None:
        kw["restitution"] = rule  # SimParams names the choices if it is none of them
    params = base.replace(**kw)
    return resolve_hydro(params, hydro) if hydro in HYDRO_CHOICES else params


@dataclass
class ViewChoices:
    """What the URL sets beside the run's parameters.

    Attributes
    ----------
    hydro_choice : str
        Entry of the hydrodynamics menu.
    speed : float or None
        Speed limit, a/U0 per s (None: as fast as possible).
    paused : bool
        Build the first run but do not step it.
    color : {"speed", "density"}
    window : float or None
        Kymograph window, a/U0 (None: the whole run); without a URL
        argument :func:`default_window` of the first run's pipe.
    run : str or None
        Run file on the server to replay at once.
    replay_t : float or None
        First replay time, a/U0 (None: the file's end).
    warnings : list of str
        Arguments that were ignored, and why.
    """

    hydro_choice: str
    speed: float = None
    paused: bool = False
    color: str = "speed"
    window: float = DEFAULT_WINDOW
    run: str = None
    replay_t: float = None
    warnings: list = field(default_factory=list)


def view_from_args(args, params):
    """:class:`ViewChoices` from URL arguments; ``params``: the first run's."""
    v = ViewChoices(hydro_choice=url_arg(args, "hydro", _default_hydro_choice(params.hydro)))
    sp = url_arg(args, "speed")
    if sp is not None:
        try:
            v.speed = float(sp)
        except ValueError:
            v.warnings.append(f"ignored speed={sp!r}: not a number")
    v.paused = url_arg(args, "paused", "0").lower() in ("1", "true", "yes")
    color = url_arg(args, "color", "speed")
    v.color = color if color in ("speed", "density") else "speed"
    v.window = default_window(params.box[2])
    win = url_arg(args, "window")
    if win is not None:
        try:
            v.window = None if win == "all" else float(win)
        except ValueError:
            pass
    v.run = url_arg(args, "run") or None
    rt = url_arg(args, "replay_t")
    try:
        v.replay_t = None if rt is None else float(rt)
    except ValueError:
        v.replay_t = None
    return v
