"""The measuring core shared by the charts of ``granviz bench --out DIR``.

Every chart is measured in one process and one run, single-threaded
(:func:`one_thread`: BLAS and OpenMP limited to one thread; the matrices of
N = 30 are 60 x 60, where threads on a shared 2-core machine only add
noise, and the numba kernels are serial anyway), with medians over
repeats. Two ways to keep ratios honest on a machine whose load comes and
goes: a :class:`Yardstick` block timed right before every measured block
(costs are ratios to it, scaled by its median), and
:func:`interleaved_seconds` (the variants timed in turn in every repeat).

Each chart writes a PNG (:func:`new_figure`, :func:`save_figure`) and a JSON
file (:func:`write_json`: numpy values become Python ones, NaN and inf
become ``null``). Progress goes through :func:`log`, which
:func:`log_to` points at a callable for the length of a run.
"""

from __future__ import annotations

import contextlib
import json
import time

import numpy as np

from granviz.checks import json_safe
from granviz.runs.sampling import DT_SAMPLE
from sim import SimParams, Simulation

__all__ = ["COST_DT", "DT_SAMPLE", "SCENE", "Yardstick", "interleaved_seconds", "log",
           "log_to", "new_figure", "one_thread", "save_figure", "write_json"]

#: Costs are per this much simulated time (a/U0): per step at dt = 0.05.
COST_DT = 0.05
#: Paper run the charts measure in (Table I, run (b): N = 30, St' = 10).
SCENE = "b"

_LOG = [None]


def log(msg):
    """Report progress ``msg`` (str) to the callable set by :func:`log_to`, if any."""
    fn = _LOG[0]
    if fn is not None:
        fn(msg)


@contextlib.contextmanager
def log_to(fn):
    """Send :func:`log` messages to ``fn(str)`` inside the ``with`` block."""
    before = _LOG[0]
    _LOG[0] = fn
    try:
        yield
    finally:
        _LOG[0] = before


@contextlib.contextmanager
def one_thread():
    """Limit BLAS and OpenMP to one thread; yields a note for the JSON."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl ships with scipy's stack here
        yield "threadpoolctl missing: thread pools not limited"
        return
    with threadpool_limits(limits=1):
        yield "BLAS and OpenMP limited to 1 thread (threadpoolctl)"


def write_json(path, data):
    """Write ``data`` as indented strict JSON (NaN and inf as null); returns ``path``."""
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(json_safe(data, keep_inf=False), fh, indent=1, allow_nan=False)
        fh.write("\n")
    return path


def new_figure(figsize):
    """A matplotlib Figure on the Agg canvas (no pyplot state); ``figsize`` in inches."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path):
    """Save ``fig`` as a PNG at ``path`` (:func:`granviz.render.figures.save_png`)."""
    from granviz.render.figures import save_png
    return save_png(fig, path)


class Yardstick:
    """A fixed workload timed next to every measurement, to factor out load.

    The machines this runs on are shared (2 virtual cores, other jobs come
    and go): the same work can take twice as long a minute later. Each
    measured block is paired with a block of this yardstick - the default
    SD run (b), N = 30 - timed right before it; costs are reported as the
    median over repeats of (block / yardstick) times the yardstick's median
    over the whole run. Ratios measured seconds apart hold; absolute times
    are those of the yardstick's median load.

    Parameters
    ----------
    target_s : float
        Wall seconds one yardstick block aims at.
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
        """Median wall seconds per a/U0 over the blocks timed so far."""
        return float(np.median(self.samples))

    def summary(self):
        """The yardstick for the JSON: blocks timed, median, min, max in us per COST_DT."""
        a = np.array(self.samples)
        return {"what": "sd, run (b) defaults, N = 30", "blocks": len(a),
                "median_us": 1e6 * COST_DT * float(np.median(a)),
                "min_us": 1e6 * COST_DT * float(a.min()),
                "max_us": 1e6 * COST_DT * float(a.max())}


def interleaved_seconds(fns, repeats, min_time=0.05):
    """Seconds per call of each function, timed in turn in every repeat.

    Interleaving puts all of them under the same load of the shared
    machine in each repeat; ratios are taken per repeat.

    Parameters
    ----------
    fns : dict of str to callable
        The variants, each called with no arguments.
    repeats : int
        Timed rounds.
    min_time : float
        Wall seconds a timed block aims at (calls per block are set from
        one warm call).

    Returns
    -------
    dict of str to list of float
        Per variant, ``repeats`` wall seconds per call.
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
