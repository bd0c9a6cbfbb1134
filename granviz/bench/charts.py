"""Speed against accuracy: the four charts of ``granviz bench --out DIR`` (issue 5).

Everything is measured in one process and one run, single-threaded (BLAS and
OpenMP limited to one thread: the matrices of N = 30 are 60 x 60, where
threads on a shared 2-core machine only add noise; numba kernels are serial
anyway), with medians over repeats. Each chart is a PNG and a JSON file in
``out``:

1. ``accuracy_cost`` - error against cost of every measured setting of the
   hydrodynamics in paper run (b), the Pareto front marked. Also written as
   ``fidelity.json``, the table the ``auto`` fidelity reads
   (:mod:`granviz.fidelity`).
2. ``time_step`` - error against dt of the exact relaxation update, explicit
   Euler and RK4 for one relaxing sphere, against the analytic solution.
3. ``scaling`` - cost per step against N at fixed area fraction, in parts,
   with fitted exponents, and the iterative solve that replaces the dense one.
4. ``peers`` - the periodic RPY mobility product of this code, of its plain
   numpy twin and of pystokes, same configuration and accuracy, as ratios.

How chart 1 measures (DESIGN.md, "Diagnostics"; the same paired-window idea
as :func:`granviz.bench.core.dt_convergence_paired`): independent runs
cannot resolve a 1 % change of V-bar (its scatter between seeds is ~4 % over
3000 a/U0). A reference trajectory (:data:`REFERENCE`) provides states; from
each state every setting runs a window of ``settle`` + ``measure`` a/U0 and
the window-mean V-bar of the measure part is compared with the reference's
from the same state. The settle part (3 St') lets the velocities relax to
the setting's own terminal velocities; within the window the trajectories
have not decorrelated, so the paired difference measures the setting's
error, not the noise. Terminal-velocity errors compare the terminal
velocities a setting actually holds (stale ones included) with the
reference model's at the same configuration.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import sys
import time

import numpy as np

from sim import SimParams, Simulation

from granviz.fidelity import KNOBS, cheapest_row

__all__ = ["run_charts", "candidate_settings", "chart_accuracy_cost", "chart_time_step",
           "chart_scaling", "chart_peers", "pareto_front", "REFERENCE", "COST_DT",
           "AMORTISE_TIME", "DT_SAMPLE"]

#: Reference of chart 1: SD with a tight Ewald tolerance, the finest table
#: and the largest lubrication cut-off the core covers (sim.lubrication
#: S_TABLE_MAX = 10: corrections are zero beyond it), small dt.
REFERENCE = {"hydro": "sd", "tol": 1e-12, "table_spacing": 0.05, "r_lub": 10.0,
             "hydro_every": 1, "hydro_move": 0.0, "dt": 0.05}
#: Costs are per this much simulated time (a/U0): per step at dt = 0.05.
COST_DT = 0.05
#: One-off setup (table build) is spread over a run this long (a/U0): the
#: paper's runs (16384 samples of 0.3).
AMORTISE_TIME = 6000.0
#: Sampling interval of the observables (DESIGN.md).
DT_SAMPLE = 0.3
#: Paper run the accuracy is measured in.
SCENE = "b"

_LOG = [None]


def _log(msg):
    fn = _LOG[0]
    if fn is not None:
        fn(msg)


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------

@contextlib.contextmanager
def _one_thread():
    """Limit BLAS and OpenMP to one thread; yields a note for the JSON."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl ships with scipy's stack here
        yield "threadpoolctl missing: thread pools not limited"
        return
    with threadpool_limits(limits=1):
        yield "BLAS and OpenMP limited to 1 thread (threadpoolctl)"


def _clean(x):
    """JSON-able copy: numpy scalars and arrays to Python, non-finite to None."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


def _write_json(path, data):
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(_clean(data), fh, indent=1, allow_nan=False)
        fh.write("\n")
    return path


def _new_figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path):
    from granviz.render.figures import save_png
    return save_png(fig, path)


def pareto_front(cost, error):
    """Mask of the Pareto-optimal points (no other is cheaper and as accurate).

    Parameters
    ----------
    cost, error : (n,) float arrays
        Lower is better in both. Non-finite entries are never on the front;
        errors within 1e-9 relative of each other count as equal.

    Returns
    -------
    (n,) bool array
    """
    c = np.asarray(cost, dtype=float)
    e = np.asarray(error, dtype=float)
    ok = np.isfinite(c) & np.isfinite(e)
    front = np.zeros(len(c), bool)
    rtol = 1e-9  # errors equal to round-off count as equal
    for i in np.flatnonzero(ok):
        e_le = e <= e[i] + rtol * abs(e[i])
        e_lt = e < e[i] - rtol * abs(e[i])
        dominated = ok & (c <= c[i]) & e_le & ((c < c[i]) | e_lt)
        front[i] = not dominated.any()
    return front


def _fit_exponent(n, t):
    n = np.asarray(n, float)
    t = np.asarray(t, float)
    ok = (n > 0) & (t > 0) & np.isfinite(t)
    if ok.sum() < 2:
        return float("nan"), float("nan")
    p, c = np.polyfit(np.log(n[ok]), np.log(t[ok]), 1)
    return float(p), float(math.exp(c))


class _Yardstick:
    """A fixed workload timed next to every measurement, to factor out load.

    The machines this runs on are shared (2 virtual cores, other jobs come
    and go): the same work can take twice as long a minute later. Each
    measured block is paired with a block of this yardstick - the default
    SD run (b), N = 30 - timed right before it; costs are reported as the
    median over repeats of (block / yardstick) times the yardstick's median
    over the whole run. Ratios measured seconds apart hold; absolute times
    are those of the yardstick's median load.
    """

    def __init__(self, target_s=0.05):
        self.sim = Simulation(SimParams.preset(SCENE))
        self.sim.step(20)
        self.dt = self.sim.params.dt
        t0 = time.perf_counter()
        self.sim.step(20)
        est = (time.perf_counter() - t0) / 20
        self.steps = max(5, int(target_s / max(est, 1e-7)))
        self.samples = []

    def seconds_per_time(self):
        """Wall seconds per a/U0 of one yardstick block (also recorded)."""
        t0 = time.perf_counter()
        self.sim.step(self.steps)
        v = (time.perf_counter() - t0) / (self.steps * self.dt)
        self.samples.append(v)
        return v

    def median(self):
        return float(np.median(self.samples))

    def summary(self):
        a = np.array(self.samples)
        return {"what": "sd, run (b) defaults, N = 30", "blocks": len(a),
                "median_us": 1e6 * COST_DT * float(np.median(a)),
                "min_us": 1e6 * COST_DT * float(a.min()),
                "max_us": 1e6 * COST_DT * float(a.max())}


def _cost_rounds(cands, state, rounds, target_s, yard):
    """Steady cost of every setting against the yardstick, interleaved rounds.

    Each setting continues its own simulation from ``state``; in every round
    each setting runs one block of about ``target_s`` wall seconds (whole
    multiples of ``hydro_every``), right after a yardstick block. Returns,
    per setting, (us per COST_DT a/U0, parts in the same unit).
    """
    names = ("mobility", "lubrication", "solve", "collisions")
    sims = []
    for c in cands:
        p = c["params"]
        st = dict(state)
        st["step_count"] = 0
        st["vt_step"] = -1
        s = Simulation.from_state(p, st)
        s.profile = True  # the parts are timed (the Python-driven path)
        k = p.hydro_every if p.hydro_every < 10 ** 5 else 1
        s.step(max(k, 10))  # compiled kernels, tables, first updates
        t0 = time.perf_counter()
        s.step(max(k, 10))
        est = (time.perf_counter() - t0) / max(k, 10)
        n = max(1, int(target_s / max(est, 1e-7)))
        n = int(math.ceil(n / k)) * k
        sims.append((s, n, p.dt))
    ratios = [[] for _ in sims]
    part_ratios = [{k: [] for k in names} for _ in sims]
    for _ in range(rounds):
        for i, (s, n, dt) in enumerate(sims):
            y = yard.seconds_per_time()
            before = dict(s.timings)
            t0 = time.perf_counter()
            s.step(n)
            ratios[i].append((time.perf_counter() - t0) / (n * dt) / y)
            for k in names:
                part_ratios[i][k].append((s.timings[k] - before[k]) / (n * dt) / y)
    scale = 1e6 * COST_DT * yard.median()
    costs = [scale * float(np.median(r)) for r in ratios]
    parts = [{k: scale * float(np.median(v)) for k, v in pr.items()} for pr in part_ratios]
    return costs, parts


# --------------------------------------------------------------------------
# chart 1: accuracy against cost
# --------------------------------------------------------------------------

def _label(knobs, base):
    h = knobs["hydro"]
    if knobs == {k: REFERENCE[k] for k in KNOBS}:
        return "reference"
    parts = [h]
    names = {"tol": "tol", "table_spacing": "h", "r_lub": "r_lub", "hydro_every": "every",
             "hydro_move": "move", "dt": "dt"}
    relevant = {"none": ("dt",), "rpy": ("tol", "table_spacing", "hydro_every", "hydro_move", "dt"),
                "sd": tuple(names)}[h]
    for k in relevant:
        if knobs[k] != base[k]:
            if k == "hydro_every" and knobs["hydro_move"] > 0 and knobs[k] >= 10 ** 5:
                continue  # "move" alone: the step count is only a backstop
            parts.append(f"{names[k]}={knobs[k]:g}")
    if len(parts) == 1 and h == base["hydro"]:
        parts.append("(default)")
    return " ".join(parts)


def candidate_settings(quick=False):
    """The settings chart 1 measures: one knob at a time from the default, and combinations.

    Returns
    -------
    list of dict
        Each with "group", "label", "params" (SimParams of run (b)) and
        "knobs" (the :data:`granviz.fidelity.KNOBS` values).
    """
    base_p = SimParams.preset(SCENE)
    base = {k: getattr(base_p, k) for k in KNOBS}
    out = []
    seen = set()

    def add(group, **changes):
        p = base_p.replace(**changes)
        knobs = {k: getattr(p, k) for k in KNOBS}
        key = tuple(knobs[k] for k in KNOBS)
        if key in seen:
            return
        seen.add(key)
        out.append({"group": group, "label": _label(knobs, base), "params": p, "knobs": knobs})

    add("reference", **REFERENCE)
    for h in ("none", "rpy", "sd"):
        add("hydro", hydro=h)
    never = 10 ** 6  # hydro_every large enough that only hydro_move triggers
    if quick:
        add("tol", tol=1e-4)
        add("r_lub", r_lub=6.0)
        add("hydro_every", hydro_every=5)
        add("dt", dt=0.3)
        add("combined", r_lub=8.0, dt=0.3)
        return out
    for tol in (1e-2, 1e-3, 1e-4, 1e-6, 1e-8, 1e-12):
        add("tol", tol=tol)
    for h in (0.05, 0.2, 0.4, 1.0):
        add("table_spacing", table_spacing=h)
    for r in (2.5, 3.0, 5.0, 6.0, 8.0, 10.0):
        add("r_lub", r_lub=r)
    for k in (2, 5, 10, 20):
        add("hydro_every", hydro_every=k)
    for m in (0.02, 0.05, 0.1, 0.2, 0.5):
        add("hydro_move", hydro_every=never, hydro_move=m)
    # time steps that divide the 0.3 sampling interval (granviz.runs.runner needs it)
    for dt in (0.025, 0.05, 0.1, 0.15, 0.3):
        add("dt", dt=dt)
    for r in (5.0, 6.0, 8.0, 10.0):
        for every in (1, 2, 4):
            add("combined", r_lub=r, dt=0.3, hydro_every=every)
        add("combined", r_lub=r, hydro_every=never, hydro_move=0.2)
        add("combined", r_lub=r, dt=0.3, tol=1e-4, table_spacing=0.4)
    for every in (1, 4):
        add("combined", hydro="rpy", dt=0.3, hydro_every=every)
    add("combined", hydro="none", dt=0.3)
    return out


def _cost_class(knobs):
    """Settings with equal per-step work: tol and table spacing only change
    the table's values (the lookup is the same), and below the sd level the
    lubrication knobs do nothing."""
    h = knobs["hydro"]
    if h == "none":
        return ("none", knobs["dt"])
    r = knobs["r_lub"] if h == "sd" else None
    return (h, r, knobs["hydro_every"], knobs["hydro_move"], knobs["dt"])


def _reference_states(n_windows, t_start, spacing, seed=0):
    p = SimParams.preset(SCENE, seed=seed, **REFERENCE)
    s = Simulation(p)
    s.run(t_start)
    states = []
    for _ in range(n_windows):
        states.append(s.get_state())
        s.run(s.time + spacing)
    return p, states


def _window(params, state, settle, measure, ref_model, n_vt):
    """One paired window from ``state``: V-bar, wall time and held-v_t errors."""
    st = dict(state)
    st["step_count"] = 0
    st["vt_step"] = -1  # recompute terminal velocities at the first step
    s = Simulation.from_state(params, st)
    s.profile = True  # the parts are timed (the Python-driven path)
    dt = params.dt
    every = max(1, int(round(DT_SAMPLE / dt)))
    n_settle = int(round(settle / dt))
    n_meas = int(round(measure / dt))
    before = dict(s.timings)
    t0 = time.perf_counter()
    s.step(n_settle)
    wall = time.perf_counter() - t0
    vb = []
    vt_every = max(every, n_meas // max(n_vt, 1))
    d2 = r2 = 0.0
    dz = []
    done = 0
    next_vt = vt_every
    while done < n_meas:
        m = min(every, n_meas - done)
        t0 = time.perf_counter()
        s.step(m)
        wall += time.perf_counter() - t0
        done += m
        vb.append(-float(np.mean(s.velocities[:, 2])))
        if ref_model is not None and done >= next_vt:
            next_vt += vt_every
            held = s.get_state()["vt"]
            xz = np.ascontiguousarray(s.positions[:, [0, 2]])
            ref = ref_model.terminal_velocities(xz)
            d2 += float(np.sum((held - ref) ** 2))
            r2 += float(np.sum(ref ** 2))
            dz.append(float(np.mean(held[:, 1]) - np.mean(ref[:, 1])))
    parts = {k: s.timings[k] - before.get(k, 0.0) for k in s.timings}
    return {"vbar": float(np.mean(vb)), "wall": wall, "sim_time": (n_settle + n_meas) * dt,
            "d2": d2, "r2": r2, "dz": dz, "parts": parts, "collisions": s.n_collisions}


def _table_setup_seconds(box, tol, spacing):
    from sim.mobility import MobilityTable
    return MobilityTable(box, tol=tol, spacing=spacing).build_seconds


def _long_run(params, t_skip, n_samples):
    """Slab series, heights and z-velocities of one run sampled every 0.3 a/U0."""
    from granviz.analysis.density import slab_density

    s = Simulation(params)
    s.run(t_skip)
    every = max(1, int(round(DT_SAMPLE / params.dt)))
    z = np.empty((n_samples, params.n))
    vz = np.empty((n_samples, params.n))
    t0 = time.perf_counter()
    for i in range(n_samples):
        s.step(every)
        z[i] = s.positions[:, 2]
        vz[i] = s.velocities[:, 2]
    wall = time.perf_counter() - t0
    lz = params.box[2]
    return slab_density(z, lz, n_slabs=20, rule="count"), z, vz, wall


def _alpha_runs(rows, labels, seeds, t_skip, n_samples):
    """alpha and long-run V-bar (mean +- SE over 10 blocks) of some settings."""
    from granviz.analysis.spectra import analyze_series

    out = {}
    for lab in labels:
        row = next(r for r in rows if r["label"] == lab)
        alphas, errs, vbars, blocks = [], [], [], []
        for sd in seeds:
            p = row["params"].replace(seed=sd)
            _log(f"  long run {lab!r} seed {sd} ({t_skip + n_samples * DT_SAMPLE:.0f} a/U0)")
            slabs, z, vz, _ = _long_run(p, t_skip, n_samples)
            res = analyze_series(slabs, z, vz, p.box[2], DT_SAMPLE, kymo_input="positions")
            alphas.append(res["alpha"])
            errs.append(res["alpha_err"])
            vbars.append(res["V_bar"])
            blocks.extend(-vz.reshape(10, -1).mean(axis=1))
        a = np.array(alphas)
        e = np.array(errs)
        b = np.array(blocks)
        out[lab] = {"alpha": float(np.mean(a)),
                    "alpha_err": float(np.sqrt(np.sum(e ** 2)) / len(e)),
                    "alpha_runs": a, "alpha_err_runs": e, "vbar": float(np.mean(vbars)),
                    "vbar_se": float(b.std(ddof=1) / math.sqrt(len(b))),
                    "seeds": list(seeds), "t_total": t_skip + n_samples * DT_SAMPLE}
    ref = out.get("reference")
    if ref is not None:
        for lab, d in out.items():
            d["alpha_diff"] = d["alpha"] - ref["alpha"]
            d["alpha_diff_err"] = math.hypot(d["alpha_err"], ref["alpha_err"])
            d["vbar_rel_diff"] = d["vbar"] / ref["vbar"] - 1.0
            d["vbar_rel_diff_se"] = math.hypot(d["vbar_se"], ref["vbar_se"]) / ref["vbar"]
    return out


def chart_accuracy_cost(quick=False, n_windows=None, settle=None, measure=None,
                        alpha=None, seed=0, rounds=None):
    """Chart 1 data: error against cost of every candidate setting in run (b).

    Parameters
    ----------
    quick : bool
        A few settings and short windows (for tests; about 20 s).
    n_windows : int, optional
        Paired windows per setting (default 40, quick 3).
    settle, measure : float, optional
        Window parts in a/U0 (default 30 + 30 = 3 St' each; quick 10 + 10).
    alpha : bool, optional
        Also measure alpha and V-bar in long runs (16384 samples, 2 seeds)
        of a few settings (default: not in quick mode).
    rounds : int, optional
        Interleaved timing rounds against the yardstick (default 5, quick 2).
    seed : int
        Seed of the reference trajectory.

    Returns
    -------
    dict
        "rows" (one per setting: "label", "group", "overrides", "cost_us",
        "cost_us_measured", "setup_s", "parts_us", "vt_err", "vbar_err",
        "vbar_err_se", "vbar_err_bound", "pareto", "pareto_vt"), "reference"
        (its own error against the direct Ewald sum), "windows", "alpha".
    """
    from sim.hydro import HydroModel, terminal_velocities

    n_windows = n_windows or (3 if quick else 40)
    settle = settle if settle is not None else (10.0 if quick else 30.0)
    measure = measure if measure is not None else (10.0 if quick else 30.0)
    alpha = (not quick) if alpha is None else alpha
    rounds = rounds or (2 if quick else 5)
    t_start = 50.0 if quick else 300.0
    spacing = settle + measure
    cands = candidate_settings(quick)
    _log(f"chart 1: reference trajectory, {n_windows} states ...")
    ref_p, states = _reference_states(n_windows, t_start, spacing, seed)
    box = ref_p.box
    ref_model = HydroModel(box, "sd", ref_p.n, tol=REFERENCE["tol"],
                           spacing=REFERENCE["table_spacing"], r_lub=REFERENCE["r_lub"],
                           gap_min=ref_p.gap_min)
    # the runnable reference (table) against the stated one (direct Ewald sum)
    d2 = r2 = 0.0
    dzs = []
    vbar_static = []
    for st in states:
        xz = np.ascontiguousarray(st["xz"])
        pos = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
        direct = terminal_velocities(pos, box, "sd", tol=REFERENCE["tol"],
                                     r_lub=REFERENCE["r_lub"], gap_min=ref_p.gap_min,
                                     method="direct")[:, [0, 2]]
        tab = ref_model.terminal_velocities(xz)
        d2 += float(np.sum((tab - direct) ** 2))
        r2 += float(np.sum(direct ** 2))
        dzs.append(float(np.mean(tab[:, 1] - direct[:, 1])))
        vbar_static.append(-float(np.mean(direct[:, 1])))
    vbar_static = float(np.mean(vbar_static))
    reference = {"knobs": dict(REFERENCE), "scene": SCENE,
                 "vt_err_vs_direct": math.sqrt(d2 / r2),
                 "vbar_err_vs_direct": abs(float(np.mean(dzs))) / vbar_static,
                 "vbar_static": vbar_static,
                 "note": ("errors are against SD with the direct Ewald sum at tol 1e-12 and "
                          "lubrication for every pair closer than 10 a (the cut-off of the "
                          "core's lubrication table); V-bar still moves like c / r_lub at "
                          "r_lub = 10, see 'r_lub_tail'")}
    rows = []
    ref_vbar = None
    setups = {}
    for c in cands:
        p = c["params"]
        kn = c["knobs"]
        wins = [_window(p, st, settle, measure, ref_model, 10 if not quick else 3)
                for st in states]
        vb = np.array([w["vbar"] for w in wins])
        if c["group"] == "reference":
            ref_vbar = vb
        rel = (vb - ref_vbar) / ref_vbar.mean()
        se = float(rel.std(ddof=1) / math.sqrt(len(rel))) if len(rel) > 1 else float("nan")
        per_time = np.array([w["wall"] / w["sim_time"] for w in wins])
        sim_total = sum(w["sim_time"] for w in wins)
        parts = {k: 1e6 * COST_DT * sum(w["parts"][k] for w in wins) / sim_total
                 for k in ("mobility", "lubrication", "solve", "collisions")}
        d2 = sum(w["d2"] for w in wins)
        r2 = sum(w["r2"] for w in wins)
        if kn["hydro"] == "none":
            setup = 0.0
        else:
            key = (kn["tol"], kn["table_spacing"])
            if key not in setups:
                setups[key] = _table_setup_seconds(box, *key)
            setup = setups[key]
        row = {"label": c["label"], "group": c["group"], "overrides": dict(kn),
               "params": p, "cost_us_windows": 1e6 * COST_DT * float(np.median(per_time)),
               "setup_s": setup, "parts_us_windows": parts,
               "vt_err": math.sqrt(d2 / r2) if r2 > 0 else float("nan"),
               "vbar_err": float(rel.mean()), "vbar_err_se": se,
               "vbar_window_mean": float(vb.mean())}
        if c["group"] == "reference":
            # paired against itself: what is left is its distance to the direct sum
            row["vbar_err"] = reference["vbar_err_vs_direct"]
            row["vbar_err_se"] = 0.0
            row["vt_err"] = reference["vt_err_vs_direct"]
        row["vbar_err_bound"] = abs(row["vbar_err"]) + 2.0 * row["vbar_err_se"]
        rows.append(row)
        _log(f"  {c['label']:38s} V-bar err {100 * row['vbar_err']:+8.3f}% +- "
             f"{100 * se:.3f}%  v_t err {row['vt_err']:.2e}")
    _log(f"chart 1: timing {len(cands)} settings, {rounds} rounds against the yardstick ...")
    yard = _Yardstick(0.01 if quick else 0.04)
    costs, parts = _cost_rounds(cands, states[0], rounds, 0.01 if quick else 0.04, yard)
    for r, cst, pt in zip(rows, costs, parts):
        r["cost_us_measured"] = cst
        r["parts_us"] = pt
        _log(f"  {r['label']:38s} {cst:8.1f} us per {COST_DT:g} a/U0")
    # equal per-step work, equal cost: the median over the class
    classes = {}
    for r in rows:
        classes.setdefault(_cost_class(r["overrides"]), []).append(r["cost_us_measured"])
    for r in rows:
        r["cost_class_us"] = float(np.median(classes[_cost_class(r["overrides"])]))
        r["cost_us"] = r["cost_class_us"] + 1e6 * r["setup_s"] * COST_DT / AMORTISE_TIME
    cost = np.array([r["cost_us"] for r in rows])
    front = pareto_front(cost, [r["vbar_err_bound"] for r in rows])
    front_vt = pareto_front(cost, [r["vt_err"] for r in rows])
    for r, f, fv in zip(rows, front, front_vt):
        r["pareto"] = bool(f)
        r["pareto_vt"] = bool(fv)
    # the lubrication cut-off tail: error(r_lub) ~ e_inf + c / r_lub, fitted
    # on the one-knob r_lub sweep (and the default) for r_lub >= 4
    lub = sorted((r["overrides"]["r_lub"], r["vbar_err"]) for r in rows
                 if r["group"] == "r_lub" or r["label"] == "sd (default)")
    rl = np.array([x for x, _ in lub if x >= 4.0])
    ee = np.array([y for x, y in lub if x >= 4.0])
    tail = {"r_lub": [x for x, _ in lub], "vbar_err": [y for _, y in lub]}
    if len(rl) >= 3:
        c1, c0 = np.polyfit(1.0 / rl, ee, 1)
        tail.update({"c": float(c1), "err_inf": float(c0),
                     "rel_change_10_to_inf": float(-c1 / 10.0),
                     "fit": "vbar_err = err_inf + c / r_lub on r_lub >= 4"})
    reference["r_lub_tail"] = tail
    result = {"scene": SCENE, "n_windows": n_windows, "settle": settle, "measure": measure,
              "t_start": t_start, "reference": reference, "rows": rows, "rounds": rounds,
              "yardstick": yard.summary(),
              "cost_metric": (f"wall us per {COST_DT} a/U0 simulated, single-threaded (steps "
                              f"only): median over interleaved rounds of the ratio to a yardstick "
                              f"block timed just before, times the yardstick's median; then the "
                              f"median over settings of equal per-step work; plus the table "
                              f"build spread over {AMORTISE_TIME:g} a/U0"),
              "error_metric": ("V-bar: mean relative difference of paired window means to the "
                               "reference, bound = |mean| + 2 SE over windows; v_t: RMS of "
                               "(held - reference) over RMS reference, both (N, 2)")}
    if alpha:
        chosen = cheapest_row(rows, 0.01)
        labels = ["reference", "sd (default)", "rpy", "none"]
        labels = [lab for lab in labels if any(r["label"] == lab for r in rows)]
        if chosen is not None and chosen["label"] not in labels:
            labels.append(chosen["label"])
        _log("chart 1: alpha and V-bar from long runs ...")
        result["alpha"] = _alpha_runs(rows, labels, seeds=(0, 1), t_skip=300.0, n_samples=16384)
    else:
        result["alpha"] = {}
    return result


_GROUP_STYLE = {
    "reference": ("reference", "black"), "hydro": ("hydro level", "tab:red"),
    "tol": ("Ewald tol", "tab:blue"), "table_spacing": ("table spacing", "tab:cyan"),
    "r_lub": ("lubrication cut-off", "tab:green"),
    "hydro_every": ("update every k steps", "tab:orange"),
    "hydro_move": ("update on move", "tab:pink"), "dt": ("time step", "tab:purple"),
    "combined": ("combinations", "tab:brown")}


def _error_panel(ax, rows, key, front_key, floor, numbers=None):
    """Scatter of error against cost by group, the front as a staircase."""
    for g, (name, col) in _GROUP_STYLE.items():
        sel = [r for r in rows if r["group"] == g]
        if not sel:
            continue
        x = np.array([r["cost_us"] for r in sel])
        y = np.array([r[key] for r in sel])
        low = y < floor
        ax.scatter(x[~low], y[~low], s=30, color=col, label=name, zorder=3)
        if low.any():  # below the axis: drawn on it, pointing down
            ax.scatter(x[low], np.full(low.sum(), floor * 1.15), marker="v", s=60,
                       color=col, zorder=3)
    fr = sorted((r for r in rows if r[front_key]), key=lambda r: r["cost_us"])
    fx = [r["cost_us"] for r in fr]
    fy = [max(r[key], floor * 1.15) for r in fr]
    ax.step(fx, fy, where="post", color="0.3", lw=1.2, zorder=2, label="Pareto front")
    ax.scatter(fx, fy, s=120, facecolors="none", edgecolors="black", lw=1.3, zorder=4)
    if numbers:
        for r, y in zip(fr, fy):
            ax.annotate(str(numbers[r["label"]]), (r["cost_us"], y), fontsize=8,
                        fontweight="bold", xytext=(5, 4), textcoords="offset points", zorder=5)
    ax.axhline(0.01, color="0.5", ls=":", lw=1)
    ax.annotate("1 %", xy=(0.005, 0.0112), xycoords=("axes fraction", "data"), fontsize=8,
                color="0.4")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(floor, None)
    ax.set_xlabel(f"cost: wall µs per {COST_DT:g} a/U0 simulated (= per step at dt = {COST_DT:g})")
    ax.grid(True, which="major", alpha=0.3)


def _plot_accuracy_cost(res, path):
    fig = _new_figure((20.0, 11.0))
    gs = fig.add_gridspec(2, 3, width_ratios=[1.0, 1.0, 0.95])
    ax_vt, ax_vb = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1])
    ax_al, ax_ck = fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[1, 1])
    ax_tab = fig.add_subplot(gs[:, 2])
    rows = res["rows"]
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["cost_us"])
    numbers = {r["label"]: i + 1 for i, r in enumerate(front)}
    floor = 1e-4
    _error_panel(ax_vt, rows, "vt_err", "pareto_vt", floor)
    ax_vt.set_title("(a) terminal velocities held by the run: RMS error", fontsize=11)
    ax_vt.set_ylabel("relative error against the reference")
    ax_vt.legend(fontsize=8, loc="lower left", ncol=2)
    _error_panel(ax_vb, rows, "vbar_err_bound", "pareto", floor, numbers)
    ax_vb.set_title("(b) V-bar: |paired error| + 2 SE (numbers: the front, right)",
                    fontsize=11)
    ax_vb.set_ylabel("relative error of V-bar")
    ax_vb.text(0.99, 0.98, "v: below the axis (the reference: "
               f"{res['reference']['vbar_err_vs_direct']:.0e} against the direct sum)",
               transform=ax_vb.transAxes, ha="right", va="top", fontsize=8)
    al = res.get("alpha") or {}
    if al:
        ref = al.get("reference")
        if ref:
            ax_al.axhspan(ref["alpha"] - 2 * ref["alpha_err"], ref["alpha"] + 2 * ref["alpha_err"],
                          color="0.85", zorder=0, label="reference +- 2 SE")
        for k, (lab, d) in enumerate(al.items()):
            r = next(r for r in rows if r["label"] == lab)
            col = _GROUP_STYLE[r["group"]][1]
            ax_al.errorbar(r["cost_us"], d["alpha"], yerr=2 * d["alpha_err"], fmt="o",
                           color=col, capsize=3)
            ax_al.annotate(lab, (r["cost_us"], d["alpha"]), fontsize=8,
                           xytext=(6, 8 if k % 2 else -12), textcoords="offset points")
            if ref:
                x = r["vbar_err"]
                ax_ck.errorbar(x, d["vbar_rel_diff"], xerr=2 * r["vbar_err_se"],
                               yerr=2 * d["vbar_rel_diff_se"], fmt="o", color=col, capsize=3)
                ax_ck.annotate(lab, (x, d["vbar_rel_diff"]), fontsize=8, xytext=(6, 6),
                               textcoords="offset points")
        ax_al.axhline(-1.47, color="tab:red", ls="--", lw=1, label="paper, run (b): -1.47 +- 0.03")
        ax_al.set_xscale("log")
        ax_al.legend(fontsize=8, loc="center right")
        lo, hi = ax_ck.get_xlim()
        ax_ck.plot([min(lo, -0.05), hi], [min(lo, -0.05), hi], color="0.5", lw=1, ls="--",
                   label="equal")
        ax_ck.set_xscale("symlog", linthresh=0.05)
        ax_ck.set_yscale("symlog", linthresh=0.05)
        ax_ck.legend(fontsize=8, loc="upper left")
    else:
        for ax in (ax_al, ax_ck):
            ax.text(0.5, 0.5, "not measured in quick mode\n(needs 16384 samples per run)",
                    ha="center", va="center", transform=ax.transAxes)
    ax_al.set_title("(c) alpha, 2 seeds x 16384 samples (+- 2 SE)", fontsize=11)
    ax_al.set_xlabel(f"cost: wall µs per {COST_DT:g} a/U0 simulated")
    ax_al.set_ylabel("alpha")
    ax_al.grid(True, alpha=0.3)
    ax_ck.set_title("(d) check: V-bar error of long runs against the paired windows",
                    fontsize=11)
    ax_ck.set_xlabel("paired-window V-bar error (+- 2 SE)")
    ax_ck.set_ylabel("long-run V-bar difference (+- 2 SE, 2 seeds x 4915 a/U0)")
    ax_ck.grid(True, alpha=0.3)
    ax_tab.axis("off")
    lines = ["Pareto front on V-bar (panel b)", "",
             f"{'#':>2s}  {'setting':38s} {'us':>6s} {'V-bar err':>10s}"]
    for r in front:
        lines.append(f"{numbers[r['label']]:2d}  {r['label'][:38]:38s} {r['cost_us']:6.1f} "
                     f"{100 * r['vbar_err_bound']:9.2f}%")
    tail = res["reference"].get("r_lub_tail", {})
    lines += ["", "reference: sd, tol 1e-12, table 0.05, r_lub 10, dt 0.05",
              "  errors against the direct Ewald sum at the same settings;",
              f"  {res['n_windows']} windows of {res['settle']:g} + {res['measure']:g} a/U0",
              "  (settle, then measure) from a reference run"]
    if "rel_change_10_to_inf" in tail:
        lines += [f"lubrication tail: V-bar error ~ c / r_lub, c = {tail['c']:.3f};",
                  f"  r_lub 10 -> inf would move V-bar {100 * tail['rel_change_10_to_inf']:+.1f} %"]
    if al:
        lines += ["", "long runs (panels c, d): 2 seeds x (300 + 4915) a/U0",
                  f"{'setting':38s} {'alpha':>13s} {'V-bar':>7s}"]
        for lab, d in al.items():
            lines.append(f"{lab[:38]:38s} {d['alpha']:6.3f}+-{d['alpha_err']:.3f} "
                         f"{d['vbar']:7.4f}")
        lines.append("paper, run (b): alpha -1.47 +- 0.03, V-bar 0.28")
    ax_tab.text(0.0, 1.0, "\n".join(lines), family="monospace", fontsize=9.5, va="top",
                transform=ax_tab.transAxes)
    fig.suptitle("Accuracy against cost, paper run (b): N = 30, 6 x 2 x 80, St' = 10; "
                 "reference SD with the direct Ewald sum at tol 1e-12 and r_lub = 10",
                 fontsize=13)
    return _save(fig, path)


def _fidelity_table(res, scaling=None):
    rows = []
    for r in res["rows"]:
        rows.append({k: r[k] for k in ("label", "group", "overrides", "cost_us", "cost_us_measured",
                                       "cost_class_us", "setup_s", "vt_err", "vbar_err",
                                       "vbar_err_se", "vbar_err_bound", "pareto")})
    base = SimParams.preset(SCENE)
    expo = {}
    if scaling:
        for h, d in scaling.get("fits", {}).items():
            expo[h] = d.get("total", {}).get("exponent")
    return {"schema": "granviz.fidelity/1",
            "measured_on": {"preset": SCENE, "n": base.n, "box": list(base.box), "st": base.st},
            "reference": res["reference"], "cost_metric": res["cost_metric"],
            "error_metric": res["error_metric"], "cost_exponent_n": expo, "rows": rows}


# --------------------------------------------------------------------------
# chart 2: time step
# --------------------------------------------------------------------------

def _analytic_relaxation(t, st, amp, omega):
    """v(t) of St' dv/dt = v_t(t) - v, v(0) = 0, v_t = -1 + amp sin(omega t)."""
    e = math.exp(-t / st)
    w = omega * st
    forced = math.sin(omega * t) - w * math.cos(omega * t) + w * e
    return -(1.0 - e) + amp / (1.0 + w * w) * forced


def _integrate(method, st, dt, t_end, amp, omega, cap=1e8, min_steps=100):
    from sim.integrate import relax_euler, relax_exact, relax_rk4

    # at least min_steps: an instability needs steps to show, whatever dt
    n = max(min_steps, int(math.ceil(t_end / dt - 1e-9)))
    xa = np.zeros(1)
    va = np.zeros(1)
    vta = np.zeros(1)
    x = v = 0.0
    worst = 0.0
    for i in range(n):
        vt = -1.0 + amp * math.sin(omega * i * dt)  # held over the step
        if method == "exact":
            vta[0] = vt
            relax_exact(xa, va, vta, dt, st)
            v = float(va[0])
        elif method == "euler":
            x, v = relax_euler(x, v, vt, dt, st)
        else:
            x, v = relax_rk4(x, v, vt, dt, st)
        err = abs(v - _analytic_relaxation((i + 1) * dt, st, amp, omega))
        if not err <= cap:  # also catches nan
            return cap, True
        worst = max(worst, err)
    return worst, False


def chart_time_step(quick=False):
    """Chart 2 data: error of the relaxation velocity against dt.

    One sphere from rest, St' dv/dt = v_t - v (DESIGN.md item 2), two cases:
    constant v_t = -1, and v_t = -1 + 0.3 sin(2 pi t / 20) held over each
    step at its start value (as the simulation holds v_t; period 20 a/U0 ~
    the time a cluster takes to pass a sphere). Error: max over the steps
    (up to t_end, and at least 100 steps) of |v_n - v(t_n)| against the
    analytic solution, U0; a run whose error passes 1e8 is marked diverged.
    """
    sts = (0.1, 1.0, 10.0, 100.0)
    ratios = np.geomspace(1e-2, 1e2, 13 if quick else 41)
    cases = {"constant": (0.0, 0.0), "varying": (0.3, 2.0 * math.pi / 20.0)}
    out = {"st": sts, "cases": {}, "limits": {"euler": 2.0, "rk4": 2.785},
           "methods": ["exact", "euler", "rk4"]}
    for name, (amp, om) in cases.items():
        per_st = {}
        for st in sts:
            t_end = 20.0 * st if name == "constant" else max(5.0 * st, 60.0)
            dts = ratios * st
            res = {}
            for m in ("exact", "euler", "rk4"):
                errs, div = [], []
                for dt in dts:
                    if t_end / dt > (2e4 if quick else 1e5):
                        errs.append(float("nan"))
                        div.append(False)
                        continue
                    e, d = _integrate(m, st, dt, t_end, amp, om)
                    errs.append(e)
                    div.append(d)
                res[m] = {"error": errs, "diverged": div}
            per_st[str(st)] = {"dt": dts, "t_end": t_end, **res}
        out["cases"][name] = per_st
    return out


def _plot_time_step(res, path):
    fig = _new_figure((17.0, 8.0))
    axs = fig.subplots(2, 4, sharey="row")
    lims = {"constant": (1e-17, 3e8), "varying": (1e-6, 3e8)}
    colors = {"exact": "tab:green", "euler": "tab:red", "rk4": "tab:blue"}
    names = {"exact": "exact update", "euler": "explicit Euler", "rk4": "RK4"}
    titles = {"constant": "constant v_t", "varying": "v_t = -1 + 0.3 sin(2 pi t/20), held per step"}
    for row, case in enumerate(("constant", "varying")):
        for col, st in enumerate(res["st"]):
            ax = axs[row, col]
            d = res["cases"][case][str(st)]
            dts = np.asarray(d["dt"])
            for m in ("exact", "euler", "rk4"):
                e = np.array([np.nan if v is None else v for v in d[m]["error"]], float)
                dv = np.asarray(d[m]["diverged"], bool)
                y = np.maximum(e, 1e-17)
                ax.plot(dts, y, "-o", ms=3, color=colors[m], label=names[m])
                if dv.any():
                    ax.scatter(dts[dv], y[dv], marker="x", s=40, color=colors[m])
            ax.axvline(2.0 * st, color="tab:red", ls=":", lw=1)
            ax.axvline(2.785 * st, color="tab:blue", ls=":", lw=1)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_ylim(*lims[case])
            ax.set_title(f"St' = {st:g}: {titles[case]}" if col == 0 else f"St' = {st:g}",
                         fontsize=10)
            ax.grid(True, alpha=0.3)
            if row == 1:
                ax.set_xlabel("dt (a/U0)")
            if col == 0:
                ax.set_ylabel("max |v - v_exact| (U0)")
    axs[0, 0].legend(fontsize=8, loc="upper left")
    fig.suptitle("Time step: one relaxing sphere against the analytic solution "
                 "(explicit Euler diverges past dt = 2 St'; the exact update stays bounded)\n"
                 "dotted lines: dt = 2 St' (Euler limit) and 2.785 St' (RK4 limit); "
                 "x: diverged (error > 1e8); at least 100 steps per point", fontsize=11)
    return _save(fig, path)


# --------------------------------------------------------------------------
# chart 3: scaling with N
# --------------------------------------------------------------------------

def _gmres_solve(xz, box, r_lub, gap_min, tol, spacing, repeats=3):
    """Iterative SD solve: (I + M L) v = M F by GMRES (dense M product, sparse L).

    The replacement of the two dense Cholesky factorisations (O(N^3)) by
    O(N^2) mobility products (Brady & Bossis 1988 solve R v = F with
    R = M^-1 + L; multiplying by M gives a system that needs only M x and
    the sparse lubrication L x). Both solves are timed back to back,
    ``repeats`` times (medians); the shared mobility assembly is left out
    of both. Returns a dict: "gmres_us", "dense_solve_us", "iterations",
    "max_abs_diff" (against the dense solve), "info", "lub_nnz".
    """
    import scipy.sparse as sps
    import scipy.sparse.linalg as spla

    from sim.hydro import HydroModel
    from sim.resistance import add_lubrication

    n = len(xz)
    hm = HydroModel(box, "sd", n, tol=tol, spacing=spacing, r_lub=r_lub, gap_min=gap_min)
    v_dense = hm.terminal_velocities(xz).ravel()
    m = hm.mobility(xz)
    m = np.triu(m) + np.triu(m, 1).T  # the kernel may fill one triangle only
    f = np.zeros(2 * n)
    f[1::2] = -1.0
    t_dense, t_it = [], []
    for _ in range(repeats):
        before = hm.timings["solve"]
        hm.terminal_velocities(xz)
        t_dense.append(hm.timings["solve"] - before)
        t0 = time.perf_counter()
        lub = np.zeros((2 * n, 2 * n))
        add_lubrication(lub, xz, box[1], box[0], box[2], r_lub, gap_min)
        ls = sps.csr_matrix(lub)
        its = [0]

        def count(_):
            its[0] += 1

        op = spla.LinearOperator((2 * n, 2 * n), matvec=lambda x: x + m @ (ls @ x), dtype=float)
        v, info = spla.gmres(op, m @ f, rtol=1e-10, restart=300, maxiter=3000, callback=count,
                             callback_type="pr_norm")
        t_it.append(time.perf_counter() - t0)
    return {"gmres_us": 1e6 * float(np.median(t_it)),
            "dense_solve_us": 1e6 * float(np.median(t_dense)), "iterations": its[0],
            "max_abs_diff": float(np.max(np.abs(v - v_dense))), "info": int(info),
            "lub_nnz": int(ls.nnz)}


def chart_scaling(quick=False, repeats=5):
    """Chart 3 data: cost per step against N at fixed area fraction (Lz = 80 N / 30).

    For hydro none / rpy / sd (run (b) settings otherwise): median over
    ``repeats`` interleaved blocks of steps, each paired with a yardstick
    block (:class:`_Yardstick`), split into the simulation's timed parts
    ("other" = the rest); fitted exponents t ~ N^p on N >= 60; and for
    N >= 60 the iterative solve (:func:`_gmres_solve`) against the dense one.
    """
    ns = (15, 30, 60) if quick else (15, 30, 60, 120, 250, 500)
    repeats = max(2, min(repeats, 3) if quick else repeats)
    out = {"n": ns, "hydro": {}, "fits": {}, "iterative": []}
    parts_names = ("mobility", "lubrication", "solve", "collisions")
    target = 0.02 if quick else 0.15
    yard = _Yardstick(0.01 if quick else 0.04)
    runs = []
    for hydro in ("none", "rpy", "sd"):
        for n in ns:
            box = (6.0, 2.0, 80.0 * n / 30.0)
            p = SimParams.preset(SCENE, n=n, box=box, hydro=hydro)
            t0 = time.perf_counter()
            s = Simulation(p)
            setup = time.perf_counter() - t0
            s.profile = True  # the parts are timed (the Python-driven path)
            s.step(3)
            t0 = time.perf_counter()
            s.step(2)
            est = (time.perf_counter() - t0) / 2
            steps = int(min(2000, max(1, target / max(est, 1e-7))))
            runs.append({"hydro": hydro, "n": n, "box": box, "params": p, "sim": s,
                         "steps": steps, "setup": setup, "ratios": [],
                         "parts": {k: [] for k in parts_names}})
    for _ in range(repeats):
        for r in runs:
            y = yard.seconds_per_time() * r["params"].dt  # seconds per yardstick step
            s = r["sim"]
            before = dict(s.timings)
            t0 = time.perf_counter()
            s.step(r["steps"])
            r["ratios"].append((time.perf_counter() - t0) / r["steps"] / y)
            for k in parts_names:
                r["parts"][k].append((s.timings[k] - before[k]) / r["steps"] / y)
    scale = 1e6 * yard.median() * SimParams.preset(SCENE).dt  # us per yardstick step
    by_hydro = {}
    for r in runs:
        d = {"n": r["n"], "lz": r["box"][2], "steps": r["steps"], "setup_s": r["setup"],
             "total_us": scale * float(np.median(r["ratios"]))}
        for k in parts_names:
            d[k + "_us"] = scale * float(np.median(r["parts"][k]))
        d["other_us"] = max(0.0, d["total_us"] - sum(d[k + "_us"] for k in parts_names))
        by_hydro.setdefault(r["hydro"], []).append(d)
        _log(f"  scaling {r['hydro']} N={r['n']}: {d['total_us']:.0f} us per step")
        if r["hydro"] == "sd" and r["n"] >= 60:
            s, p = r["sim"], r["params"]
            xz = np.ascontiguousarray(s.positions[:, [0, 2]])
            it = _gmres_solve(xz, r["box"], p.r_lub, p.gap_min, p.tol, p.table_spacing,
                              repeats=max(2, repeats // 2))
            out["iterative"].append({"n": r["n"], **it})
    if not quick:
        # one size further for the solve alone (a random placement; no stepping)
        from sim.placement import random_placement
        n = 1000
        box = (6.0, 2.0, 80.0 * n / 30.0)
        p = SimParams.preset(SCENE, n=n, box=box)
        xz = np.ascontiguousarray(random_placement(n, box, seed=0, max_seconds=30.0))
        _log(f"  iterative against dense solve, N={n} ...")
        it = _gmres_solve(xz, box, p.r_lub, p.gap_min, p.tol, p.table_spacing, repeats=2)
        out["iterative"].append({"n": n, **it})
    out["yardstick"] = yard.summary()
    for hydro in ("none", "rpy", "sd"):
        per = by_hydro[hydro]
        out["hydro"][hydro] = per
        big = [d for d in per if d["n"] >= 60]
        if len(big) < 3:
            big = per
        fits = {}
        for k in ("total",) + parts_names:
            col = [d[k + "_us"] for d in big]
            if max(col) <= 0:
                continue
            pexp, c = _fit_exponent([d["n"] for d in big], col)
            fits[k] = {"exponent": pexp, "prefactor_us": c}
        out["fits"][hydro] = fits
    out["verdict"] = _scaling_verdict(out)
    return out


def _scaling_verdict(out):
    f = out["fits"].get("sd", {})
    v = {}
    if "solve" in f:
        ps, cs = f["solve"]["exponent"], f["solve"]["prefactor_us"]
        rest = [f[k] for k in ("mobility", "lubrication", "collisions") if k in f]

        def rest_at(n):
            return sum(r["prefactor_us"] * n ** r["exponent"] for r in rest)

        grid = np.geomspace(15, 1e5, 2000)
        solve = cs * grid ** ps
        over = grid[solve > np.array([rest_at(n) for n in grid])]
        v["solve_exponent"] = ps
        v["n_solve_dominates"] = float(over[0]) if over.size else float("nan")
        total = f["total"]
        for budget_ms in (10.0, 100.0):
            v[f"n_at_{budget_ms:g}ms_per_step"] = float(
                (1e3 * budget_ms / total["prefactor_us"]) ** (1.0 / total["exponent"]))
    it = out.get("iterative") or []
    if len(it) >= 2:
        # local exponents from the two largest sizes: at small N the
        # iterative solve is dominated by per-iteration Python overhead
        top = sorted(it, key=lambda d: d["n"])[-2:]
        pi, ci = _fit_exponent([d["n"] for d in top], [d["gmres_us"] for d in top])
        pd, cd = _fit_exponent([d["n"] for d in top], [d["dense_solve_us"] for d in top])
        v["gmres_exponent"] = pi
        v["dense_solve_exponent_on_same_n"] = pd
        v["exponents_from_n"] = [d["n"] for d in top]
        faster = [d["n"] for d in it if d["gmres_us"] < d["dense_solve_us"]]
        if faster:
            v["n_gmres_measured_faster"] = min(faster)
        if math.isfinite(pi) and math.isfinite(pd) and pd > pi:
            v["n_gmres_beats_dense"] = float((ci / cd) ** (1.0 / (pd - pi)))
        v["gmres_iterations"] = [d["iterations"] for d in it]
    return v


def _n_ticks(ax, ns):
    from matplotlib.ticker import FixedLocator, NullLocator

    ax.xaxis.set_major_locator(FixedLocator(list(ns)))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticklabels([str(int(x)) for x in ns])


def _plot_scaling(res, path):
    fig = _new_figure((15.0, 6.4))
    ax, ax2 = fig.subplots(1, 2)
    sd = res["hydro"]["sd"]
    n = np.array([d["n"] for d in sd], float)
    colors = {"mobility": "tab:blue", "lubrication": "tab:green", "solve": "tab:red",
              "collisions": "tab:orange", "other": "0.5", "total": "black"}
    fits = res["fits"]["sd"]
    for k in ("total", "mobility", "lubrication", "solve", "collisions"):
        y = np.array([d[k + "_us"] for d in sd])
        lab = k
        if k in fits:
            lab += f"  (N^{fits[k]['exponent']:.2f})"
        ax.plot(n, np.maximum(y, 1e-2), "-o", ms=4, color=colors[k], label=lab,
                lw=2 if k == "total" else 1.2)
    for h, ls in (("rpy", "--"), ("none", ":")):
        d = res["hydro"][h]
        y = [x["total_us"] for x in d]
        e = res["fits"][h].get("total", {}).get("exponent", float("nan"))
        ax.plot([x["n"] for x in d], y, ls, color="black", label=f"{h} total  (N^{e:.2f})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    _n_ticks(ax, n)
    ax.set_xlabel("N (Lz = 80 N / 30: area fraction fixed at run (b)'s 0.196)")
    ax.set_ylabel("wall µs per step (single thread)")
    ax.set_title("(a) cost per step of sd, in parts; rpy and none totals", fontsize=11)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(True, which="major", alpha=0.3)
    it = res.get("iterative") or []
    if it:
        ni = [d["n"] for d in it]
        ax2.plot(ni, [d["dense_solve_us"] for d in it], "-o", color="tab:red",
                 label="dense: 2 Cholesky (M^-1, then R)")
        ax2.plot(ni, [d["gmres_us"] for d in it], "-s", color="tab:purple",
                 label="GMRES on (I + M L) v = M F")
        for d in it:
            ax2.annotate(f"{d['iterations']} it.", (d["n"], d["gmres_us"]), fontsize=8,
                         xytext=(4, -10), textcoords="offset points")
        ax2.set_xscale("log")
        ax2.set_yscale("log")
        _n_ticks(ax2, ni)
        ax2.legend(fontsize=8, loc="upper left")
    v = res.get("verdict", {})
    lines = []
    if all(math.isfinite(v.get(k, float("nan"))) for k in
           ("n_solve_dominates", "n_at_10ms_per_step", "n_at_100ms_per_step")):
        lines.append(f"dense solve ~ N^{v['solve_exponent']:.2f}; it outgrows all other parts "
                     f"from N ~ {v['n_solve_dominates']:.0f}")
        lines.append(f"10 ms per step at N ~ {v['n_at_10ms_per_step']:.0f}, "
                     f"100 ms at N ~ {v['n_at_100ms_per_step']:.0f}")
    if math.isfinite(v.get("n_gmres_beats_dense", float("nan"))):
        lines.append(f"between N = {v['exponents_from_n'][0]} and {v['exponents_from_n'][1]}: "
                     f"GMRES ~N^{v['gmres_exponent']:.2f}, dense ~N^"
                     f"{v['dense_solve_exponent_on_same_n']:.2f}; crossing at N ~ "
                     f"{v['n_gmres_beats_dense']:.0f}")
    if "n_gmres_measured_faster" in v:
        lines.append(f"measured: GMRES faster from N = {v['n_gmres_measured_faster']}")
    ax2.text(0.02, 0.02, "\n".join(lines), transform=ax2.transAxes, fontsize=9, va="bottom")
    ax2.set_xlabel("N")
    ax2.set_ylabel("wall µs per solve")
    ax2.set_title("(b) the solve: dense Cholesky against an iterative replacement", fontsize=11)
    ax2.grid(True, which="major", alpha=0.3)
    fig.suptitle("Scaling: cost per step against N, paper run (b) settings", fontsize=12)
    return _save(fig, path)


# --------------------------------------------------------------------------
# chart 4: peers
# --------------------------------------------------------------------------

def _random_cube(n, side, seed):
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        c = rng.random(3) * side
        ok = True
        for q in pts:
            d = c - q
            d -= side * np.round(d / side)
            if d @ d < 4.0 * 1.0001:
                ok = False
                break
        if ok:
            pts.append(c)
    return np.array(pts)


def _pystokes_status():
    try:
        import pystokes  # noqa: F401
        import pystokes.periodic as pp
        v = np.zeros(3)
        pp.Rbm(radius=1.0, particles=1, viscosity=1.0 / (6.0 * np.pi), boxSize=10.0).mobilityTT(
            v, np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 1.0]))
        return pp, getattr(pystokes, "__version__", "unknown"), None
    except Exception as exc:  # any failure to import or run is the finding
        return None, None, f"{type(exc).__name__}: {exc}"


def chart_peers(quick=False, repeats=5):
    """Chart 4 data: the periodic RPY mobility product M F, three implementations.

    Same configuration (random non-overlapping spheres in a cubic cell:
    pystokes' periodic module supports only cubes) and the same accuracy:
    each implementation's velocities are compared with this code's at
    tol 1e-13; pystokes' lattice sums (Nb image boxes, Nm Fourier modes at
    its own xi = sqrt(pi)/L) are raised until its error is at most ``tol``.
    Times are medians, single thread; ratios are peer / this code.
    """
    from sim import ewald

    pp, version, error = _pystokes_status()
    configs = [(30, 10.0)] if quick else [(30, 10.0), (100, 15.0)]
    tols = (1e-6,) if quick else (1e-6, 1e-10)
    reps = max(2, min(repeats, 3) if quick else repeats)
    out = {"pystokes": {"version": version, "error": error}, "cases": []}
    for n, side in configs:
        pos = _random_cube(n, side, seed=1)
        box = (side, side, side)
        f = np.zeros(3 * n)
        f[2::3] = -1.0
        v_ref = ewald.periodic_mobility(pos, box, tol=1e-13) @ f
        for tol in tols:
            case = {"n": n, "side": side, "tol": tol,
                    "volume_fraction": n * 4.0 * math.pi / 3.0 / side ** 3}
            fns = {"ours": lambda: ewald.periodic_mobility(pos, box, tol=tol) @ f}
            xi, rc, kc = ewald.ewald_parameters(box, tol)
            n_k = 4.0 / 3.0 * math.pi * (kc * side / (2 * math.pi)) ** 3
            if n * (n - 1) / 2 * n_k * 8 * 2 < 4e8:  # bytes of its pair x k temporaries
                fns["numpy"] = lambda: ewald.periodic_mobility_numpy(pos, box, tol=tol) @ f
            else:
                case["numpy"] = {"skipped": "its pair x k-vector temporaries would exceed 400 MB"}
            if pp is not None:
                case["pystokes"], fn = _pystokes_case(pp, pos, side, f, v_ref, tol)
                if fn is not None:
                    fns["pystokes"] = fn
            else:
                case["pystokes"] = {"skipped": error}
            for name, fn in fns.items():
                v = fn()
                case.setdefault(name, {})["max_abs_err"] = float(np.max(np.abs(v - v_ref)))
            times = _interleaved_seconds(fns, reps)
            for name, ts in times.items():
                case[name]["seconds"] = float(np.median(ts))
                if name != "ours":
                    case[name]["ratio"] = float(np.median(np.array(ts) / np.array(times["ours"])))
            out["cases"].append(case)
            _log(f"  peers N={n} L={side:g} tol={tol:g}: ours {1e3 * case['ours']['seconds']:.2f} "
                 f"ms, numpy {case['numpy'].get('ratio', float('nan')):.1f}x, pystokes "
                 f"{case['pystokes'].get('ratio', float('nan')):.1f}x")
    return out


def _interleaved_seconds(fns, repeats, min_time=0.05):
    """Seconds per call of each function, timed in turn in every repeat.

    Interleaving puts all of them under the same load of the shared
    machine in each repeat; ratios are taken per repeat.
    """
    inner = {}
    for name, fn in fns.items():
        fn()
        t0 = time.perf_counter()
        fn()
        inner[name] = max(1, int(min_time / max(time.perf_counter() - t0, 1e-7)))
    out = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(inner[name]):
                fn()
            out[name].append((time.perf_counter() - t0) / inner[name])
    return out


def _pystokes_case(pp, pos, side, f, v_ref, tol):
    """Cheapest (Nb, Nm) of pystokes' periodic sum reaching ``tol``; (info, fn or None).

    Cost grows with Nb^3 (real-space image boxes) and Nm^3 (Fourier
    modes); for each Nb the modes are raised until the error is within
    ``tol`` or stops falling (then the real-space sum limits it).
    """
    n = len(pos)
    r = np.ascontiguousarray(pos.T.ravel())          # pystokes: [x..., y..., z...]
    fp = np.ascontiguousarray(f.reshape(n, 3).T.ravel())
    rbm = pp.Rbm(radius=1.0, particles=n, viscosity=1.0 / (6.0 * np.pi), boxSize=side)

    def run(nb, nm):
        v = np.zeros(3 * n)
        rbm.mobilityTT(v, r, fp, nb, nm)
        return v.reshape(3, n).T.ravel()

    scan = []
    chosen = None
    for nb in (1, 2, 3, 4):
        prev = math.inf
        for nm in range(2, 26, 2):
            err = float(np.max(np.abs(run(nb, nm) - v_ref)))
            scan.append({"Nb": nb, "Nm": nm, "max_abs_err": err})
            if err <= tol:
                # (2 Nb + 1)^3 image boxes plus Nm^3 modes per pair
                work = (2 * nb + 1) ** 3 + nm ** 3
                if chosen is None or work < chosen["terms_per_pair"]:
                    chosen = {"Nb": nb, "Nm": nm, "terms_per_pair": work}
                break  # more modes at this Nb only cost more
            if err > 0.5 * prev:
                break  # the real-space sum (Nb) limits the error now
            prev = err
    res = {"scan": scan}
    if chosen is None:
        best = min(scan, key=lambda d: d["max_abs_err"])
        res["skipped"] = (f"no Nb <= 4, Nm <= 24 reached the tolerance; best error "
                          f"{best['max_abs_err']:.1e} at Nb={best['Nb']}, Nm={best['Nm']}")
        return res, None
    res.update(chosen)
    return res, (lambda: run(chosen["Nb"], chosen["Nm"]))


def _plot_peers(res, path):
    fig = _new_figure((12.0, 5.6))
    ax = fig.subplots()
    cases = res["cases"]
    labels = [f"N={c['n']}, L={c['side']:g}, tol {c['tol']:g}\n"
              f"this code: {1e3 * c['ours']['seconds']:.2f} ms" for c in cases]
    x = np.arange(len(cases))
    w = 0.38
    for j, (key, col) in enumerate((("numpy", "tab:blue"), ("pystokes", "tab:orange"))):
        vals = [c[key].get("ratio", np.nan) for c in cases]
        bars = ax.bar(x + (j - 0.5) * w, np.nan_to_num(vals, nan=0.0), w, color=col,
                      label={"numpy": "plain numpy (periodic_mobility_numpy)",
                             "pystokes": "pystokes.periodic.Rbm.mobilityTT"}[key])
        for b, v, c in zip(bars, vals, cases):
            if np.isfinite(v):
                extra = (f"\nNb={c[key]['Nb']}, Nm={c[key]['Nm']}" if key == "pystokes" else "")
                ax.annotate(f"{v:.1f}x{extra}", (b.get_x() + b.get_width() / 2, v),
                            ha="center", va="bottom", fontsize=8)
            else:
                ax.annotate("n/a", (b.get_x() + b.get_width() / 2, 1.0), ha="center",
                            va="bottom", fontsize=8)
    ax.axhline(1.0, color="black", lw=1)
    ax.set_yscale("log")
    top = max([c[k].get("ratio", 1.0) for c in cases for k in ("numpy", "pystokes")] + [1.0])
    ax.set_ylim(0.5, 8.0 * top)
    ax.set_xticks(x)
    ax.set_xticklabels(labels)
    ax.set_ylabel("wall time of M F, relative to this code (sim.ewald, numba)")
    ax.set_title("Peers: periodic RPY mobility product M F in a cubic cell, same configuration "
                 "and accuracy, one thread\nratio = peer time / this code's time (median of "
                 "interleaved repeats)", fontsize=10)
    ps = res["pystokes"]
    if ps.get("error"):
        ax.text(0.01, 0.97, f"pystokes unavailable: {ps['error']}", transform=ax.transAxes,
                fontsize=8, va="top")
    else:
        ax.text(0.01, 0.97, f"pystokes {ps['version']}", transform=ax.transAxes, fontsize=8,
                va="top")
    ax.legend(fontsize=9, loc="upper right", ncol=2)
    ax.grid(True, axis="y", alpha=0.3)
    return _save(fig, path)


# --------------------------------------------------------------------------
# all four
# --------------------------------------------------------------------------

def run_charts(out, quick=False, repeats=5, log=None):
    """Measure and write the four charts (PNG + JSON) and the fidelity table to ``out``.

    Parameters
    ----------
    out : str or path-like
        Directory (created if missing). Files: ``accuracy_cost.{png,json}``,
        ``time_step.{png,json}``, ``scaling.{png,json}``, ``peers.{png,json}``,
        ``fidelity.json`` (the table :mod:`granviz.fidelity` reads) and
        ``summary.json`` (environment, the 1 % choice, the bench's own time).
    quick : bool
        Small versions of every chart (about a minute; used by the tests).
    repeats : int
        Repeats behind the timing medians of charts 3 and 4 (>= 1).
    log : callable, optional
        ``log(str)`` for progress; default: print to stderr.

    Returns
    -------
    int
        0 (the CLI's exit status).
    """
    if int(repeats) < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    os.makedirs(out, exist_ok=True)
    _pystokes_status()  # load its OpenMP runtime before the thread limit is set
    _LOG[0] = log if log is not None else (lambda m: print(m, file=sys.stderr, flush=True))
    t_all = time.perf_counter()
    clock = {}
    try:
        with _one_thread() as threads:
            t0 = time.perf_counter()
            _log("chart 2: time step ...")
            ts = chart_time_step(quick)
            _write_json(os.path.join(out, "time_step.json"), ts)
            _plot_time_step(ts, os.path.join(out, "time_step.png"))
            clock["time_step"] = time.perf_counter() - t0

            t0 = time.perf_counter()
            _log("chart 4: peers ...")
            peers = chart_peers(quick, repeats)
            _write_json(os.path.join(out, "peers.json"), peers)
            _plot_peers(peers, os.path.join(out, "peers.png"))
            clock["peers"] = time.perf_counter() - t0

            t0 = time.perf_counter()
            _log("chart 3: scaling ...")
            sc = chart_scaling(quick, repeats)
            _write_json(os.path.join(out, "scaling.json"), sc)
            _plot_scaling(sc, os.path.join(out, "scaling.png"))
            clock["scaling"] = time.perf_counter() - t0

            t0 = time.perf_counter()
            _log("chart 1: accuracy against cost ...")
            ac = chart_accuracy_cost(quick)
            rows_json = [{k: v for k, v in r.items() if k != "params"} for r in ac["rows"]]
            _write_json(os.path.join(out, "accuracy_cost.json"), {**ac, "rows": rows_json})
            _plot_accuracy_cost(ac, os.path.join(out, "accuracy_cost.png"))
            table = _fidelity_table(ac, sc)
            _write_json(os.path.join(out, "fidelity.json"), table)
            clock["accuracy_cost"] = time.perf_counter() - t0
    finally:
        _LOG[0] = None
    choice = cheapest_row(table["rows"], 0.01)
    import numba
    import scipy
    summary = {"quick": bool(quick), "repeats": int(repeats), "threads": threads,
               "seconds": {**clock, "total": time.perf_counter() - t_all},
               "choice_1pct": None if choice is None else {
                   k: choice[k] for k in ("label", "overrides", "cost_us", "vbar_err_bound")},
               "versions": {"python": platform.python_version(), "numpy": np.__version__,
                            "scipy": scipy.__version__, "numba": numba.__version__,
                            "pystokes": peers["pystokes"]},
               "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
               "files": sorted(f for f in os.listdir(out)
                               if f.endswith((".png", ".json")))}
    _write_json(os.path.join(out, "summary.json"), summary)
    return 0
