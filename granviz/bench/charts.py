"""Speed against accuracy: the four charts of ``granviz bench --out DIR``.

One module per chart, over the measuring core :mod:`granviz.bench.measure`
(single thread, medians, the yardstick, JSON and figure writing). Each chart
is a PNG and a JSON file in ``out``:

1. ``accuracy_cost`` (:mod:`granviz.bench.accuracy_cost`) - error against
   cost of every measured setting of the hydrodynamics in paper run (b), the
   Pareto front marked. Also written as ``fidelity.json``, the table the
   ``auto`` fidelity reads (:mod:`granviz.fidelity`).
2. ``time_step`` (:mod:`granviz.bench.time_step`) - error against dt of the
   exact relaxation update, explicit Euler and RK4 for one relaxing sphere,
   against the analytic solution.
3. ``scaling`` (:mod:`granviz.bench.scaling`) - cost per step against N at
   fixed area fraction, in parts, with fitted exponents, and the iterative
   solve that replaces the dense one.
4. ``peers`` (:mod:`granviz.bench.peers`) - the periodic RPY mobility
   product of this code, of its plain numpy twin
   (:mod:`granviz.bench.ewald_numpy`) and of pystokes, same configuration
   and accuracy, as ratios.

:func:`run_charts` measures all four in one process and writes them with a
``summary.json``. The names of the chart modules are re-exported here.
"""

from __future__ import annotations

import os
import platform
import sys
import time

import numpy as np

from granviz.bench.accuracy_cost import (AMORTISE_TIME, REFERENCE, candidate_settings,
                                         chart_accuracy_cost, fidelity_table, pareto_front,
                                         plot_accuracy_cost)
from granviz.bench.measure import (COST_DT, DT_SAMPLE, log as progress, log_to, one_thread,
                                   write_json)
from granviz.bench.peers import chart_peers, plot_peers, pystokes_status
from granviz.bench.scaling import chart_scaling, plot_scaling
from granviz.bench.time_step import chart_time_step, plot_time_step
from granviz.fidelity import cheapest_row

__all__ = ["run_charts", "candidate_settings", "chart_accuracy_cost", "chart_time_step",
           "chart_scaling", "chart_peers", "pareto_front", "REFERENCE", "COST_DT",
           "AMORTISE_TIME", "DT_SAMPLE"]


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
    pystokes_status()  # load its OpenMP runtime before the thread limit is set
    log_fn = log if log is not None else (lambda m: print(m, file=sys.stderr, flush=True))
    t_all = time.perf_counter()
    clock = {}
    with log_to(log_fn), one_thread() as threads:
        t0 = time.perf_counter()
        progress("chart 2: time step ...")
        ts = chart_time_step(quick)
        write_json(os.path.join(out, "time_step.json"), ts)
        plot_time_step(ts, os.path.join(out, "time_step.png"))
        clock["time_step"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        progress("chart 4: peers ...")
        peers = chart_peers(quick, repeats)
        write_json(os.path.join(out, "peers.json"), peers)
        plot_peers(peers, os.path.join(out, "peers.png"))
        clock["peers"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        progress("chart 3: scaling ...")
        sc = chart_scaling(quick, repeats)
        write_json(os.path.join(out, "scaling.json"), sc)
        plot_scaling(sc, os.path.join(out, "scaling.png"))
        clock["scaling"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        progress("chart 1: accuracy against cost ...")
        ac = chart_accuracy_cost(quick)
        rows_json = [{k: v for k, v in r.items() if k != "params"} for r in ac["rows"]]
        write_json(os.path.join(out, "accuracy_cost.json"), {**ac, "rows": rows_json})
        plot_accuracy_cost(ac, os.path.join(out, "accuracy_cost.png"))
        table = fidelity_table(ac, sc)
        write_json(os.path.join(out, "fidelity.json"), table)
        clock["accuracy_cost"] = time.perf_counter() - t0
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
    write_json(os.path.join(out, "summary.json"), summary)
    return 0
