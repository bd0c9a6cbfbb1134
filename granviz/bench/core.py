"""Speed of the simulation core: the figures behind ``granviz bench core``.

Everything is measured in one process, one run, and reported as medians
over repeats, with the plain variant as a ratio against the fast one (these
machines are shared, so absolute times drift; ratios within a run hold).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from sim import SimParams, Simulation

from granviz.bench.ewald_numpy import plain_terminal_velocities


def _median_us(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(ts))


def step_breakdown(hydro, n=30, steps=400, repeats=5, seed=0, st=10.0, warm=200):
    """Microseconds per step at one hydro level, split into its parts.

    Returns a dict with "total" (median over ``repeats`` blocks of ``steps``
    steps of the compiled path, :meth:`sim.Simulation.step`), "profiled"
    (the same blocks stepped part by part from Python, ``profile = True``)
    and "mobility", "lubrication", "solve", "collisions" (the profiled
    path's timers, per step). The two kinds of block alternate.
    """
    sim_ = Simulation(SimParams(hydro=hydro, n=n, st=st, seed=seed))
    sim_.step(warm)  # compile, and leave the initial transient
    sim_.profile = True
    sim_.step(10)
    totals, profiled = [], []
    parts = {k: [] for k in ("mobility", "lubrication", "solve", "collisions")}
    for _ in range(repeats):
        sim_.profile = False
        t0 = time.perf_counter()
        sim_.step(steps)
        totals.append((time.perf_counter() - t0) / steps)
        sim_.profile = True
        before = dict(sim_.timings)
        t0 = time.perf_counter()
        sim_.step(steps)
        profiled.append((time.perf_counter() - t0) / steps)
        for k in parts:
            parts[k].append((sim_.timings[k] - before[k]) / steps)
    out = {"total": 1e6 * float(np.median(totals)), "profiled": 1e6 * float(np.median(profiled))}
    for k, v in parts.items():
        out[k] = 1e6 * float(np.median(v))
    return out


def plain_ratio(hydro, n=30, repeats=3, seed=0):
    """(plain us, fast us, ratio) for one terminal-velocity evaluation."""
    sim_ = Simulation(SimParams(hydro=hydro, n=n, seed=seed))
    sim_.step(50)
    pos = sim_.positions
    box = sim_.params.box
    fast = _median_us(lambda: sim_.terminal_velocities(), max(20, 10 * repeats))
    plain = _median_us(lambda: plain_terminal_velocities(pos, box, hydro), repeats)
    v_fast = sim_.terminal_velocities()[:, [0, 2]]
    v_plain = plain_terminal_velocities(pos, box, hydro)
    return {"plain_us": plain, "fast_us": fast, "ratio": plain / fast,
            "max_abs_diff": float(np.max(np.abs(v_fast - v_plain)))}


_COMPILE_SNIPPET = """
import time, json
t0 = time.perf_counter()
import sim
from sim import SimParams, Simulation
t1 = time.perf_counter()
out = {"import_s": t1 - t0}
for hydro in ("none", "rpy", "sd"):
    t = time.perf_counter()
    s = Simulation(SimParams(hydro=hydro, n=30))
    s.step(2)
    out[hydro + "_first_steps_s"] = time.perf_counter() - t
print(json.dumps(out))
"""


def compile_time():
    """Seconds to import and take the first steps: cold cache, then warm.

    Runs in subprocesses with a fresh NUMBA_CACHE_DIR, so "cold" is what a
    user sees on the first run and "warm" on every run after it.
    """
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        res = {}
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-c", _COMPILE_SNIPPET], env=env,
                               capture_output=True, text=True, check=True)
            res[label] = json.loads(p.stdout.strip().splitlines()[-1])
            res[label]["total_s"] = time.perf_counter() - t0
    return res


def vbar_of(params, t_end, t_skip):
    """Mean downward speed over t_skip..t_end (time-averaged, all spheres)."""
    s = Simulation(params)
    s.run(t_skip)
    acc = 0.0
    n = 0
    every = max(1, int(round(0.3 / params.dt)))
    while s.time < t_end - 1e-9:
        s.step(every)
        acc += -float(np.mean(s.velocities[:, 2]))
        n += 1
    return acc / max(n, 1)


def dt_convergence(preset="b", dts=(0.2, 0.1, 0.05, 0.025), seeds=(0, 1, 2, 3), t_end=600.0,
                   t_skip=100.0, progress=None):
    """V-bar against dt for a paper run: relative change when dt is halved.

    For each dt, V-bar is averaged over the seeds; the change to dt/2 is
    given with its standard error across seeds (trajectories decorrelate,
    so the seed-to-seed noise is part of the comparison).
    """
    table = {}
    for dt in dts:
        vals = []
        for sd in seeds:
            vals.append(vbar_of(SimParams.preset(preset, dt=dt, seed=sd), t_end, t_skip))
            if progress:
                progress(dt, sd, vals[-1])
        table[dt] = np.array(vals)
    rows = []
    for a, b in zip(dts[:-1], dts[1:]):
        va, vb = table[a], table[b]
        diff = (va - vb) / vb.mean()
        rows.append({"dt": a, "dt_half": b, "vbar": float(va.mean()), "vbar_half": float(vb.mean()),
                     "rel_change": float(diff.mean()),
                     "rel_change_err": float(diff.std(ddof=1) / math.sqrt(len(diff)))
                     if len(diff) > 1 else float("nan")})
    return rows


def sim_rate(preset="b", dt=0.05, t_run=200.0, seed=0):
    """Simulated a/U0 per wall-second for a paper run (after compile)."""
    s = Simulation(SimParams.preset(preset, dt=dt, seed=seed))
    s.step(20)
    t0 = time.perf_counter()
    s.run(s.time + t_run)
    return t_run / (time.perf_counter() - t0)


def dt_convergence_paired(preset="b", dts=(0.3, 0.15, 0.1, 0.05, 0.025), n_windows=24,
                          window=30.0, spacing=60.0, t_start=200.0, seed=0, progress=None):
    """Systematic dt error of V-bar from paired short windows.

    Independent long runs cannot resolve a 1 % change of V-bar (the
    seed-to-seed scatter is ~4 % over 2000 a/U0). Here a reference run at
    the smallest dt provides ``n_windows`` states; from each state every dt
    runs the same ``window`` and the window-mean V-bar is compared with the
    smallest dt's from the same state. Trajectories have not decorrelated
    within a window, so the paired difference measures the step error.

    Returns
    -------
    list of dict
        For each dt: mean relative V-bar difference to the smallest dt and
        its standard error across windows.
    """
    dts = tuple(sorted(dts, reverse=True))
    dt_ref = dts[-1]
    p_ref = SimParams.preset(preset, dt=dt_ref, seed=seed)
    ref = Simulation(p_ref)
    ref.run(t_start)
    states = []
    for _ in range(n_windows):
        states.append(ref.get_state())
        ref.run(ref.time + spacing)

    def window_vbar(dt, state):
        p = p_ref.replace(dt=dt)
        st = dict(state)
        st["step_count"] = 0
        st["vt_step"] = -1
        s = Simulation.from_state(p, st)
        n = int(round(window / dt))
        every = max(1, int(round(0.3 / dt)))
        acc = []
        for _ in range(n // every):
            s.step(every)
            acc.append(-float(np.mean(s.velocities[:, 2])))
        return float(np.mean(acc))

    vals = {dt: np.array([window_vbar(dt, st) for st in states]) for dt in dts}
    if progress:
        progress(vals)
    base = vals[dt_ref]
    rows = []
    for dt in dts:
        rel = (vals[dt] - base) / base.mean()
        rows.append({"dt": dt, "vbar": float(vals[dt].mean()), "rel_diff_to_smallest": float(rel.mean()),
                     "rel_diff_err": float(rel.std(ddof=1) / math.sqrt(len(rel)))})
    return rows
