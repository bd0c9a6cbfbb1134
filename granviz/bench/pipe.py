"""Speed of the pipe path (:mod:`sim.pipe`): the figures behind ``granviz bench pipe``.

Pipes of Lz = 80 ... 10240 at the paper's density N = 0.375 Lz (N = 30 ...
3840) in a 6 x 2 x Lz cell. For each: microseconds per sd step on the pipe
path split into its parts (mobility = z-sorted pairs and their table
blocks, lubrication, solve = skyline assembly, its LU and the GMRES
iterations [+ the sparse-LU fallback], collisions = the event sweep), the
GMRES iteration count and final residual, rpy on the pipe path, and the
dense path (tabulated mobility, two Cholesky factorisations) where it fits,
all in the same run and as medians over repeats. BLAS is limited to one
thread.

Each step is timed in wall time and in the process's CPU time. The machine
this runs on is shared: under load the scheduler takes the core away for
whole time slices, which a step of 10-100 ms meets and one of 1 ms mostly
does not, so wall-time ratios between small and large N follow the load
rather than the method; the CPU time does not, and the per-sphere ratio is
reported from it (the wall one beside it, and the load average before and
after the run). Writes
``pipe_scaling.json`` and ``pipe_scaling.png`` (cost per step against N,
both paths, a line of slope 1).
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from granviz.bench.measure import one_thread, write_json
from granviz.checks import json_safe

LENGTHS = (80.0, 320.0, 800.0, 1280.0, 5120.0, 10240.0)
DENSITY = 0.375  # spheres per a of pipe: the paper's 30 in 80


def _state(n, lz, seed=0, settle=20):
    """A configuration of run (b)'s kind: random placement, then a few rpy steps."""
    from sim import SimParams, Simulation
    p = SimParams(n=n, box=(6.0, 2.0, lz), hydro="rpy", st=10.0, seed=seed,
                  hydro_method="pipe" if n >= 100 else "dense")
    s = Simulation(p)
    s.step(settle)
    return s.positions


def _median(xs):
    return float(np.median(np.asarray(xs, float)))


def pipe_step(n, lz, hydro="sd", repeats=3, steps=4, positions=None):
    """us per step on the pipe path (Simulation, hydro_method="pipe"), split in parts.

    Every repeat times ``steps`` single steps: wall time (``total_us``) and
    the process's CPU time (``cpu_us``, which the other jobs of a shared
    machine do not inflate), the parts of the wall time (mobility,
    lubrication, solve = assemble + factor + iterate + fallback,
    collisions) and each step's GMRES iterations. Medians over repeats.
    """
    from sim import SimParams, Simulation
    p = SimParams(n=n, box=(6.0, 2.0, lz), hydro=hydro, st=10.0, hydro_method="pipe")
    s = Simulation(p, positions=positions)
    s.step(1)  # compile and build the table
    pipe = s._hydro.pipe
    keys = ("mobility", "lubrication", "solve", "collisions")
    sub = ("assemble", "factor", "iterate", "fallback")
    parts = {k: [] for k in ("total", "cpu") + keys + sub}
    its, res, served = [], [], {}
    for _ in range(repeats):
        before = dict(s.timings)
        sb = dict(pipe.solve_parts)
        t0 = time.perf_counter()
        c0 = time.process_time()
        for _ in range(steps):
            s.step(1)
            its.append(pipe.last["iterations"])
            res.append(pipe.last["residual"])
            lu = pipe.last["lu"] or "none"
            served[lu] = served.get(lu, 0) + 1
        parts["cpu"].append((time.process_time() - c0) / steps)
        parts["total"].append((time.perf_counter() - t0) / steps)
        for k in keys:
            parts[k].append((s.timings[k] - before[k]) / steps)
        for k in sub:
            parts[k].append((pipe.solve_parts[k] - sb[k]) / steps)
    out = {k + "_us": 1e6 * _median(v) for k, v in parts.items()}
    out.update(n=n, lz=lz, iterations=int(max(its)), iterations_median=float(np.median(its)),
               residual=float(max(res)), served=served,
               n_pairs=int(pipe.last["n_pairs"]), n_factor=int(pipe.last.get("n_factor", 0)),
               z_cut=float(pipe.table.z_cut),
               z_precond=None if pipe.z_precond is None else float(pipe.z_precond))
    return out


def dense_step(n, lz, hydro="sd", repeats=3, steps=2, positions=None):
    """us per step on today's dense path (compiled, table far field); None if it does not fit."""
    from sim import SimParams, Simulation
    p = SimParams(n=n, box=(6.0, 2.0, lz), hydro=hydro, st=10.0, hydro_method="dense")
    t0 = time.perf_counter()
    s = Simulation(p, positions=positions)
    build = time.perf_counter() - t0
    s.step(1)
    ts, cs = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        c0 = time.process_time()
        s.step(steps)
        cs.append((time.process_time() - c0) / steps)
        ts.append((time.perf_counter() - t0) / steps)
    s.profile = True
    s.step(1)  # the part-by-part path compiles on first use
    before = dict(s.timings)
    s.step(1)
    prof = {k + "_us": 1e6 * (s.timings[k] - before[k]) for k in
            ("mobility", "lubrication", "solve", "collisions")}
    return {"n": n, "lz": lz, "total_us": 1e6 * _median(ts), "cpu_us": 1e6 * _median(cs),
            "setup_s": build, **prof}


def run(lengths=LENGTHS, repeats=3, dense_max_n=1920, log=print, steps=4):
    """All figures of ``granviz bench pipe`` as a dict."""
    res = {"density": DENSITY, "cross_section": [6.0, 2.0], "repeats": repeats,
           "steps_per_repeat": steps, "pipe": {"sd": [], "rpy": []},
           "dense": {"sd": [], "rpy": []}, "cpu_count": os.cpu_count(),
           "load_average_before": list(os.getloadavg())}
    with one_thread() as note:
        res["threads"] = note
        for lz in lengths:
            n = round(DENSITY * lz)
            log(f"Lz = {lz:g}, N = {n}: configuration ...")
            pos = _state(n, lz)
            for hydro in ("sd", "rpy"):
                log(f"  pipe {hydro} ...")
                res["pipe"][hydro].append(pipe_step(n, lz, hydro, repeats, steps,
                                                    positions=pos))
                if n <= dense_max_n:
                    log(f"  dense {hydro} ...")
                    reps = repeats if n <= 480 else 1
                    res["dense"][hydro].append(dense_step(n, lz, hydro, reps, positions=pos))
    res["load_average_after"] = list(os.getloadavg())
    sd = res["pipe"]["sd"]
    for key, name in (("cpu_us", "cpu"), ("total_us", "wall")):
        per = {d["n"]: d[key] / d["n"] for d in sd}
        if 300 in per and 3840 in per:
            res[f"per_sphere_ratio_3840_300_{name}"] = per[3840] / per[300]
    per = {d["n"]: d["total_us"] / d["n"] for d in sd}
    hyd = {d["n"]: (d["total_us"] - d["collisions_us"]) / d["n"] for d in sd}
    if 300 in per and 3840 in per:
        res["per_sphere_ratio_3840_300"] = res["per_sphere_ratio_3840_300_cpu"]
        res["per_sphere_ratio_3840_300_hydro_only"] = hyd[3840] / hyd[300]
    ns = np.array([d["n"] for d in sd], float)
    if len(ns) >= 2:
        for key in ("cpu_us", "total_us", "solve_us", "mobility_us", "collisions_us"):
            y = np.array([d[key] for d in sd])
            sel = ns >= 300
            if sel.sum() >= 2 and np.all(y[sel] > 0):
                res.setdefault("exponents_from_n300", {})[key] = float(
                    np.polyfit(np.log(ns[sel]), np.log(y[sel]), 1)[0])
    return res


def plot(res, path):
    """Chart of ``res`` (:func:`run`) at ``path`` (PNG): cost per step and per sphere-step."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.0, 5.6), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(1, 2)
    sd = res["pipe"]["sd"]
    n = np.array([d["n"] for d in sd], float)
    colors = {"total": "black", "mobility": "tab:blue", "lubrication": "tab:green",
              "solve": "tab:red", "collisions": "tab:orange"}
    for k, c in colors.items():
        y = np.array([d[k + "_us"] for d in sd])
        lab = "pipe sd: total (wall)" if k == "total" else f"pipe sd: {k}"
        ax.plot(n, np.maximum(y, 1e-1), "-o", ms=4, color=c, lw=2 if k == "total" else 1.1,
                label=lab)
    if sd and "cpu_us" in sd[0]:
        ax.plot(n, [d["cpu_us"] for d in sd], "-D", ms=4, color="tab:cyan", lw=1.6,
                label="pipe sd: total (CPU)")
    rp = res["pipe"]["rpy"]
    ax.plot([d["n"] for d in rp], [d["total_us"] for d in rp], "--s", ms=4, color="0.35",
            label="pipe rpy: total (wall)")
    for h, m in (("sd", "^"), ("rpy", "v")):
        d = res["dense"][h]
        if d:
            ax.plot([x["n"] for x in d], [x["total_us"] for x in d], ":" + m, ms=6,
                    color="tab:purple" if h == "sd" else "tab:pink", label=f"dense {h}: total")
    i0 = int(np.argmin(np.abs(n - 300))) if len(n) else 0
    if len(n):
        y0 = sd[i0]["total_us"]
        xs = np.array([n.min(), n.max()])
        ax.plot(xs, y0 * xs / n[i0], "-", color="0.7", lw=3, alpha=0.6, zorder=0,
                label="slope 1 (through pipe sd at N = 300)")
    ax.axhline(30e3, color="tab:red", lw=0.8, ls="--")
    ax.text(n.max() if len(n) else 3840, 33e3, "target: sd 30 ms at N = 3840", fontsize=8,
            color="tab:red", ha="right")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("N (Lz = N / 0.375 in 6 x 2 x Lz)")
    ax.set_ylabel("µs per step (one thread)")
    ax.set_title("(a) cost per step against N", fontsize=11)
    ax.legend(fontsize=7.5, loc="upper left")
    ax.grid(True, which="major", alpha=0.3)
    key = "cpu_us" if sd and "cpu_us" in sd[0] else "total_us"
    for d, lab, st in ((sd, "pipe sd", "-o"), (rp, "pipe rpy", "--s"),
                       (res["dense"]["sd"], "dense sd", ":^")):
        if d:
            k = key if all(key in x for x in d) else "total_us"
            ax2.plot([x["n"] for x in d], [x[k] / x["n"] for x in d], st,
                     label=f"{lab} ({'CPU' if k == 'cpu_us' else 'wall'})")
    if sd:
        ax2.plot([x["n"] for x in sd], [x["total_us"] / x["n"] for x in sd], "-", color="0.5",
                 alpha=0.6, label="pipe sd (wall)")
    if rp:
        ax2.plot([x["n"] for x in rp], [x["mobility_us"] / x["n"] for x in rp], "--",
                 color="tab:orange", alpha=0.5, label="pipe rpy: far field alone (wall)")
    for x in sd:
        ax2.annotate(f"{x.get('iterations_median', x['iterations']):g} it.",
                     (x["n"], x[key] / x["n"]), fontsize=7, xytext=(3, 4),
                     textcoords="offset points")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("N")
    ax2.set_ylabel("µs per sphere-step")
    ax2.set_title("(b) cost per sphere and step (flat = linear cost)", fontsize=11)
    ax2.legend(fontsize=8)
    ax2.grid(True, which="major", alpha=0.3)
    fig.suptitle("granviz bench pipe: the O(N) pipe path against the dense path", fontsize=12)
    fig.savefig(path)
    return path


def print_table(res, out=sys.stdout):
    """The figures of ``res`` (:func:`run`) as a text table on ``out``."""
    p = lambda *a: print(*a, file=out)  # noqa: E731
    p(f"granviz bench pipe: 6 x 2 x Lz at N = {res['density']} Lz, medians of "
      f"{res['repeats']} repeats, one thread; us per step")
    p(f"{'N':>6s} {'Lz':>6s} {'sd wall':>8s} {'sd CPU':>8s} {'mobil.':>7s} {'lubr.':>6s} "
      f"{'assem.':>7s} {'factor':>7s} {'iterate':>7s} {'collis.':>7s} {'it':>4s} "
      f"{'residual':>8s} {'rpy':>7s} {'rpy CPU':>7s} {'dense sd':>9s} {'dense rpy':>9s}")
    p("(sd parts are wall time: mobility, lubr., solve = assem. + factor + iterate "
      "[+ fallback], collis.; it: median GMRES preconditioner applications per step)")
    dsd = {d["n"]: d for d in res["dense"]["sd"]}
    drp = {d["n"]: d for d in res["dense"]["rpy"]}
    rpy = {d["n"]: d for d in res["pipe"]["rpy"]}

    def f(d, k, w):
        return f"{d[k]:{w}.0f}" if k in d else f"{'-':>{w}s}"

    for d in res["pipe"]["sd"]:
        n = d["n"]
        ds = f"{dsd[n]['total_us']:9.0f}" if n in dsd else f"{'-':>9s}"
        dr = f"{drp[n]['total_us']:9.0f}" if n in drp else f"{'-':>9s}"
        r = rpy.get(n, {})
        it = d.get("iterations_median", d["iterations"])
        p(f"{n:6d} {d['lz']:6.0f} {d['total_us']:8.0f} {f(d, 'cpu_us', 8)} "
          f"{d['mobility_us']:7.0f} {d['lubrication_us']:6.0f} {f(d, 'assemble_us', 7)} "
          f"{f(d, 'factor_us', 7)} {f(d, 'iterate_us', 7)} {d['collisions_us']:7.0f} "
          f"{it:4g} {d['residual']:8.1e} {f(r, 'total_us', 7)} {f(r, 'cpu_us', 7)} {ds} {dr}")
    if "per_sphere_ratio_3840_300" in res:
        p(f"per sphere-step, N = 3840 against N = 300: {res['per_sphere_ratio_3840_300']:.2f}x "
          f"(CPU time; wall {res.get('per_sphere_ratio_3840_300_wall', float('nan')):.2f}x)")
    if "load_average_before" in res:
        p("load average (1, 5, 15 min) before: "
          + ", ".join(f"{x:.1f}" for x in res["load_average_before"]) + "; after: "
          + ", ".join(f"{x:.1f}" for x in res.get("load_average_after", [])))
    if "exponents_from_n300" in res:
        p("power law from N = 300: " + ", ".join(
            f"{k[:-3]} N^{v:.2f}" for k, v in res["exponents_from_n300"].items()))


def main_pipe(args):
    """``granviz bench pipe [--out DIR] [--repeats R] [--quick]``."""
    out_dir = args.out or os.path.join("assets", "bench")
    os.makedirs(out_dir, exist_ok=True)
    quick = getattr(args, "quick", False)
    lengths = LENGTHS[:3] if quick else LENGTHS
    reps = 1 if quick else max(1, args.repeats)
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))
    res = run(lengths, repeats=reps, dense_max_n=480 if quick else 1920, log=log,
              steps=2 if quick else 4)
    res = json_safe(res, keep_inf=False)
    write_json(os.path.join(out_dir, "pipe_scaling.json"), res)
    plot(res, os.path.join(out_dir, "pipe_scaling.png"))
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print_table(res)
        print(f"wrote {os.path.join(out_dir, 'pipe_scaling.json')} and pipe_scaling.png")
    return 0
