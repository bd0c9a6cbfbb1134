"""``granviz bench collisions``: the contact sweep in dense clusters and long pipes.

For each row (the dense-cluster cases St' = 10 and 1 at N = 60, the
N = 120 pipe of 6 x 2 x 320 at dt 0.3, and paper runs (a)-(e)) one run
from t = 0, timed in windows of 300 a/U0: wall and CPU seconds per
window, contact events and contacts that came to rest per a/U0, steps
that hit the event cap. The figure of merit is the slowest window over
the first one ("before the cluster"), both from the same run.

Also the event search itself (:func:`sim.collisions.earliest_event`) with
the cell list along z against the all-pairs scan, in pipes of 6 x 2 x
(8 N / 3) up to N = 3840 (6 x 2 x 10240): medians of repeats, as ratios
within one run.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np

WINDOW = 300.0


def rows(quick=False, rest_speed=None, seeds=1, rest_overlap=None):
    """(name, SimParams, t_end) of the benchmark rows.

    ``rest_speed``, ``rest_overlap``: SimParams' own if None. ``seeds``: the three dense-cluster
    rows are run for seeds 0 ... seeds - 1 (their slowest window is one
    sample of a chaotic trajectory: where and when a plug forms changes from
    seed to seed), named "... seed k" when there is more than one; runs
    (a)-(e) keep seed 0.
    """
    from sim import SimParams

    seeds = int(seeds)
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    scale = 0.25 if quick else 1.0
    dense = [
        ("St'=10 N=60 6x2x80 dt0.1", dict(st=10.0, n=60, dt=0.1), 3300.0),
        ("St'=1 N=60 6x2x80 dt0.1", dict(st=1.0, n=60, dt=0.1), 1500.0),
        ("St'=10 N=120 6x2x320 dt0.3", dict(st=10.0, n=120, box=(6.0, 2.0, 320.0), dt=0.3),
         5400.0),
    ]
    out = [(name + (f" seed {k}" if seeds > 1 else ""), SimParams(**kw, seed=k), t)
           for name, kw, t in dense for k in range(seeds)]
    for label in "abcde":
        out.append((f"run ({label})", SimParams.preset(label, seed=0), 3000.0))
    if rest_speed is not None:
        out = [(n, p.replace(rest_speed=rest_speed), t) for n, p, t in out]
    if rest_overlap is not None:
        out = [(n, p.replace(rest_overlap=rest_overlap), t) for n, p, t in out]
    return [(n, p, max(WINDOW, math.ceil(scale * t / WINDOW) * WINDOW)) for n, p, t in out]


def time_row(params, t_end, progress=None):
    """Windows of :data:`WINDOW` a/U0 of one run from t = 0.

    Returns
    -------
    dict
        ``windows``: list of {t, wall_s, cpu_s, collisions_per_t, rests_per_t,
        cap_hits}; ``first_wall_s``, ``max_wall_s``, ``ratio`` (max over first,
        wall), ``ratio_cpu``; run totals per a/U0 ``collisions_per_t``,
        ``rests_per_t``; ``cap_hits``, ``rest_energy_removed``, ``min_gap``,
        ``repairs``.
    """
    from sim import Simulation

    s = Simulation(params)
    s.step(1)  # compile outside the timing
    wins = []
    worst_gap = math.inf
    while s.time < t_end - 1e-9:
        c0, r0, k0 = s.n_collisions, s.n_rest_events, s.n_event_cap_hits
        w0, p0 = time.perf_counter(), time.process_time()
        s.run(s.time + WINDOW)
        wins.append({"t": s.time, "wall_s": time.perf_counter() - w0,
                     "cpu_s": time.process_time() - p0,
                     "collisions_per_t": (s.n_collisions - c0) / WINDOW,
                     "rests_per_t": (s.n_rest_events - r0) / WINDOW,
                     "cap_hits": s.n_event_cap_hits - k0})
        worst_gap = min(worst_gap, s.min_gap())
        if progress:
            progress(wins[-1])
    first = wins[0]
    slow = max(wins, key=lambda w: w["wall_s"])
    return {"windows": wins, "first_wall_s": first["wall_s"], "max_wall_s": slow["wall_s"],
            "ratio": slow["wall_s"] / first["wall_s"],
            "ratio_cpu": max(w["cpu_s"] for w in wins) / first["cpu_s"],
            "collisions_per_t": s.n_collisions / s.time, "rests_per_t": s.n_rest_events / s.time,
            "max_collisions_per_t": max(w["collisions_per_t"] for w in wins),
            "cap_hits": s.n_event_cap_hits, "rest_energy_removed": s.rest_energy_removed,
            "min_gap": worst_gap, "repairs": s.n_repairs, "t_end": s.time}


def event_search_scaling(ns=(480, 960, 1920, 3840), repeats=5):
    """Median seconds per event search and per end-of-step overlap repair, cell list and
    all pairs, in 6 x 2 x (8 N / 3) pipes."""
    from sim.collisions import earliest_event, repair_overlaps
    from sim.placement import random_placement

    out = []
    for n in ns:
        box = (6.0, 2.0, 8.0 * n / 3.0)
        xz = random_placement(n, box, 0, wall=np.zeros((0, 2)))
        rng = np.random.default_rng(0)
        vt = np.column_stack([np.zeros(n), -np.ones(n)]) + rng.normal(scale=0.1, size=(n, 2))
        v = vt + rng.normal(scale=0.1, size=(n, 2))
        res = {}
        for cells in (True, False):
            earliest_event(xz, v, vt, np.zeros((0, 2)), box[0], box[2], 10.0, 0.1, cells)
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                ev = earliest_event(xz, v, vt, np.zeros((0, 2)), box[0], box[2], 10.0, 0.1, cells)
                ts.append(time.perf_counter() - t0)
            res[cells] = (float(np.median(ts)), ev)
        assert res[True][1] == res[False][1]
        # the end-of-step overlap repair of the same configuration
        rep = {}
        for cells in (True, False):
            ts = []
            for _ in range(repeats + 1):
                a = xz.copy()
                t0 = time.perf_counter()
                repair_overlaps(a, np.zeros((0, 2)), box[0], box[2], cells)
                ts.append(time.perf_counter() - t0)
            rep[cells] = float(np.median(ts[1:]))
        out.append({"n": n, "lz": box[2], "cells_us": 1e6 * res[True][0],
                    "all_pairs_us": 1e6 * res[False][0],
                    "ratio": res[False][0] / res[True][0],
                    "repair_cells_us": 1e6 * rep[True], "repair_all_pairs_us": 1e6 * rep[False]})
    return out


def out_path(out):
    """The JSON file ``granviz bench collisions --out`` writes: ``out`` itself, or
    ``out``/collisions.json for a directory. Raises ValueError (one line) where it
    cannot be written, so that nothing is timed for nothing."""
    out = os.path.abspath(out)
    if os.path.isdir(out):
        out = os.path.join(out, "collisions.json")
    parent = os.path.dirname(out)
    up = parent
    while not os.path.exists(up):
        up = os.path.dirname(up)
    if not os.path.isdir(up):
        raise ValueError(f"--out {out}: {up} is a file, not a directory")
    if not os.access(up, os.W_OK):
        raise ValueError(f"--out {out}: {up} is not writable")
    if os.path.exists(out) and not os.access(out, os.W_OK):
        raise ValueError(f"--out {out}: the file is not writable")
    return out


def run(out=None, quick=False, log=print, rest_speed=None, seeds=1, rest_overlap=None):
    """Time every row (:func:`rows`), print the table, write JSON to ``out`` (if given)."""
    res = {"window": WINDOW, "seeds": int(seeds), "rows": []}
    for name, p, t_end in rows(quick, rest_speed, seeds, rest_overlap):
        log(f"{name}: to t = {t_end:g} ...")
        r = time_row(p, t_end)
        r.update({"name": name, "params": p.to_dict()})
        res["rows"].append(r)
    log("event search: cell list against all pairs ...")
    res["event_search"] = event_search_scaling(ns=(480, 960) if quick else (480, 960, 1920, 3840))
    rs = res["rows"][0]["params"]["rest_speed"]
    ro = res["rows"][0]["params"]["rest_overlap"]
    print(f"granviz bench collisions: wall seconds per {WINDOW:g} a/U0, one core, rest_speed "
          f"{rs:g}, rest_overlap {ro:g}; 'first' is the first window, 'max' the slowest; ratio "
          "max/first (and the same in CPU seconds)")
    print(f"{'row':28s} {'first s':>8s} {'max s':>8s} {'ratio':>6s} {'(cpu)':>6s} "
          f"{'coll/t':>8s} {'max':>8s} {'rest/t':>7s} {'caps':>5s} {'min gap':>9s}")
    for r in res["rows"]:
        print(f"{r['name']:28s} {r['first_wall_s']:8.2f} {r['max_wall_s']:8.2f} "
              f"{r['ratio']:6.2f} {r['ratio_cpu']:6.2f} {r['collisions_per_t']:8.1f} "
              f"{r['max_collisions_per_t']:8.1f} {r['rests_per_t']:7.2f} {r['cap_hits']:5d} "
              f"{r['min_gap']:9.1e}")
    if seeds > 1:
        groups = {}
        for r in res["rows"]:
            if " seed " in r["name"]:
                groups.setdefault(r["name"].rsplit(" seed ", 1)[0], []).append(r["ratio_cpu"])
        print(f"ratio (cpu) over seeds 0-{seeds - 1}: " + "; ".join(
            f"{g}: median {np.median(v):.2f}, range {min(v):.2f}-{max(v):.2f}"
            for g, v in groups.items()))
    print("event search (one call), 6 x 2 x (8 N / 3), St' = 10, t_max 0.1:")
    for e in res["event_search"]:
        print(f"  N = {e['n']:5d}: cell list {e['cells_us']:9.1f} us, all pairs "
              f"{e['all_pairs_us']:10.1f} us, ratio {e['ratio']:7.1f}x")
    print("overlap repair (one call), same configurations:")
    for e in res["event_search"]:
        print(f"  N = {e['n']:5d}: cell list {e['repair_cells_us']:9.1f} us, all pairs "
              f"{e['repair_all_pairs_us']:10.1f} us, ratio "
              f"{e['repair_all_pairs_us'] / e['repair_cells_us']:7.1f}x")
    if out:
        from granviz.checks import json_safe
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        part = out + ".part"  # whole or not at all
        with open(part, "w") as fh:
            json.dump(json_safe(res), fh, indent=1, allow_nan=False)
        os.replace(part, out)
    return res
