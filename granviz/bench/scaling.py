"""Chart 3 of ``granviz bench --out DIR``: cost per step against N.

The number of spheres N grows at the area fraction of paper run (b)
(Lz = 80 N / 30 in a 6 x 2 x Lz cell). For each hydrodynamic level the cost
per step is measured against the :class:`~granviz.bench.measure.Yardstick`
and split into the simulation's timed parts (mobility, lubrication, solve,
collisions); exponents t ~ N^p are fitted on N >= 60. The SD solve is two
dense Cholesky factorisations, O(N^3) (Brady & Bossis 1988); its iterative
replacement, GMRES on (I + M L) v = M F with the sparse lubrication L, is
timed beside it.
"""

from __future__ import annotations

import math
import time

import numpy as np

from sim import SimParams, Simulation

from granviz.bench.measure import SCENE, Yardstick, log, new_figure, save_figure

__all__ = ["chart_scaling", "plot_scaling"]


def _fit_exponent(n, t):
    """(p, c) of t ~ c N^p by least squares in log-log; NaNs below two points."""
    n = np.asarray(n, float)
    t = np.asarray(t, float)
    ok = (n > 0) & (t > 0) & np.isfinite(t)
    if ok.sum() < 2:
        return float("nan"), float("nan")
    p, c = np.polyfit(np.log(n[ok]), np.log(t[ok]), 1)
    return float(p), float(math.exp(c))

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
    block (:class:`Yardstick`), split into the simulation's timed parts
    ("other" = the rest); fitted exponents t ~ N^p on N >= 60; and for
    N >= 60 the iterative solve (:func:`_gmres_solve`) against the dense one.
    """
    ns = (15, 30, 60) if quick else (15, 30, 60, 120, 250, 500)
    repeats = max(2, min(repeats, 3) if quick else repeats)
    out = {"n": ns, "hydro": {}, "fits": {}, "iterative": []}
    parts_names = ("mobility", "lubrication", "solve", "collisions")
    target = 0.02 if quick else 0.15
    yard = Yardstick(0.01 if quick else 0.04)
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
        log(f"  scaling {r['hydro']} N={r['n']}: {d['total_us']:.0f} us per step")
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
        log(f"  iterative against dense solve, N={n} ...")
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
    """Where the dense solve takes over, step budgets in N, GMRES against dense."""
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


def plot_scaling(res, path):
    """Draw chart 3 from :func:`chart_scaling`'s result ``res`` into the PNG ``path``."""
    fig = new_figure((15.0, 6.4))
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
    return save_figure(fig, path)
