"""Chart 1 of ``granviz bench --out DIR``: accuracy against cost, with its Pareto front.

Error against cost of every measured setting of the hydrodynamics in paper
run (b), the Pareto front marked; also written as ``fidelity.json``
(:func:`fidelity_table`), the table the ``auto`` fidelity reads
(:mod:`granviz.fidelity`).

How it measures (the same paired-window idea as
:func:`granviz.bench.core.dt_convergence_paired`): independent runs cannot
resolve a 1 % change of V-bar, whose scatter between seeds is several per
cent over thousands of a/U0. A reference trajectory (:data:`REFERENCE`)
provides states; from each state every setting runs a window of ``settle`` +
``measure`` a/U0 and the window-mean V-bar of the measure part is compared
with the reference's from the same state. The settle part (3 St') lets the
velocities relax to the setting's own terminal velocities; within the window
the trajectories have not decorrelated, so the paired difference measures
the setting's error, not the noise. Terminal-velocity errors compare the
terminal velocities a setting actually holds (stale ones included) with the
reference model's at the same configuration. Costs are timed in interleaved
rounds against the :class:`~granviz.bench.measure.Yardstick`.
"""

from __future__ import annotations

import math
import time

import numpy as np

from sim import SimParams, Simulation

from granviz.bench.measure import (COST_DT, DT_SAMPLE, SCENE, Yardstick, log, new_figure,
                                   save_figure)
from granviz.fidelity import KNOBS, cheapest_row

__all__ = ["AMORTISE_TIME", "REFERENCE", "candidate_settings", "chart_accuracy_cost",
           "fidelity_table", "pareto_front", "plot_accuracy_cost"]

#: Reference of chart 1: SD with a tight Ewald tolerance, the finest table
#: and the largest lubrication cut-off the core covers (sim.lubrication
#: S_TABLE_MAX = 10: corrections are zero beyond it), small dt.
REFERENCE = {"hydro": "sd", "tol": 1e-12, "table_spacing": 0.05, "r_lub": 10.0,
             "hydro_every": 1, "hydro_move": 0.0, "dt": 0.05}
#: One-off setup (table build) is spread over a run this long (a/U0): the
#: paper's runs (16384 samples of 0.3).
AMORTISE_TIME = 6000.0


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
def _label(knobs, base):
    """Short name of a setting: its hydro level and the knobs changed from ``base``."""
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
    """(params, states): the reference run's states every ``spacing`` a/U0 from ``t_start``."""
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
    """Wall seconds to build the mobility table of ``box`` at ``tol`` and ``spacing``."""
    from sim.mobility import MobilityTable
    return MobilityTable(box, tol=tol, spacing=spacing).build_seconds


def _long_run(params, t_skip, n_samples):
    """Slab series, heights and z-velocities of one run on the paper's sampling grid."""
    from granviz.analysis.density import slab_density
    from granviz.runs.sampling import SamplingGrid

    grid = SamplingGrid()
    s = Simulation(params)
    s.run(t_skip)
    t0 = time.perf_counter()
    res = s.step_sampled(n_samples, grid.plan(params.dt).sample_every)
    wall = time.perf_counter() - t0
    z = res.positions[:, :, 2]
    vz = res.velocities[:, :, 2]
    lz = params.box[2]
    return slab_density(z, lz, n_slabs=grid.n_slabs, rule=grid.slab_rule), z, vz, wall


def _alpha_runs(rows, labels, seeds, t_skip, n_samples):
    """alpha and long-run V-bar (mean +- SE over 10 blocks) of some settings."""
    from granviz.analysis.spectra import analyze_series

    out = {}
    for lab in labels:
        row = next(r for r in rows if r["label"] == lab)
        alphas, errs, vbars, blocks = [], [], [], []
        for sd in seeds:
            p = row["params"].replace(seed=sd)
            log(f"  long run {lab!r} seed {sd} ({t_skip + n_samples * DT_SAMPLE:.0f} a/U0)")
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
    log(f"chart 1: reference trajectory, {n_windows} states ...")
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
        log(f"  {c['label']:38s} V-bar err {100 * row['vbar_err']:+8.3f}% +- "
             f"{100 * se:.3f}%  v_t err {row['vt_err']:.2e}")
    log(f"chart 1: timing {len(cands)} settings, {rounds} rounds against the yardstick ...")
    yard = Yardstick(0.01 if quick else 0.04)
    costs, parts = _cost_rounds(cands, states[0], rounds, 0.01 if quick else 0.04, yard)
    for r, cst, pt in zip(rows, costs, parts):
        r["cost_us_measured"] = cst
        r["parts_us"] = pt
        log(f"  {r['label']:38s} {cst:8.1f} us per {COST_DT:g} a/U0")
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
        log("chart 1: alpha and V-bar from long runs ...")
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


def plot_accuracy_cost(res, path):
    """Draw chart 1 from :func:`chart_accuracy_cost`'s result ``res`` into the PNG ``path``."""
    fig = new_figure((20.0, 11.0))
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
    return save_figure(fig, path)


def fidelity_table(res, scaling=None):
    """The table :mod:`granviz.fidelity` reads, from chart 1's result ``res``.

    ``scaling`` (chart 3's result, optional) adds the fitted exponents of the
    cost in N per hydrodynamic level ("cost_exponent_n").
    """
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
