"""One browser session's background machinery, and the cap on simulations.

A :class:`DashboardSession` bundles what runs behind one dashboard tab:

- a :class:`app.buffer.SnapshotBuffer`;
- a :class:`app.worker.SimWorker` thread stepping the simulation;
- a :class:`app.rendering.RenderWorker` thread owning the PyVista plotter;
- an :class:`app.analysis.AnalysisWorker` thread computing the running
  spectrum, alpha, V-bar and V_c.

:meth:`DashboardSession.stop` stops and joins all three threads; the dashboard
calls it from ``pn.state.on_session_destroyed`` when the tab closes.

:class:`SimSlots` caps how many simulations run at once in the server
(default: the number of CPU cores). A session takes a slot before it starts
its simulation and the simulation thread gives it back when it ends.
"""

from __future__ import annotations

import itertools
import os
import threading

import numpy as np

from .analysis import AnalysisWorker
from .buffer import SnapshotBuffer
from .rendering import RenderWorker
from .worker import SimWorker

__all__ = ["SimSlots", "DashboardSession", "write_run_file", "default_max_sims"]


def default_max_sims():
    """Default cap on concurrent simulations: the number of usable cores."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


class SimSlots:
    """A counter of running simulations with a cap (thread-safe).

    Parameters
    ----------
    max_sims : int, optional
        Most simulations at once (default :func:`default_max_sims`).
    """

    def __init__(self, max_sims=None):
        max_sims = default_max_sims() if max_sims is None else max_sims
        if isinstance(max_sims, bool) or int(max_sims) != max_sims or int(max_sims) < 1:
            raise ValueError(f"max_sims must be an integer >= 1, got {max_sims!r}")
        self.max_sims = int(max_sims)
        self._lock = threading.Lock()
        self._used = 0
        self._ids = itertools.count(1)
        self.sessions = {}  # slot id -> DashboardSession, for the status page

    def try_acquire(self):
        """A slot id (int), or None if all are taken."""
        with self._lock:
            if self._used >= self.max_sims:
                return None
            self._used += 1
            return next(self._ids)

    def release(self, slot):
        with self._lock:
            if slot in self.sessions:
                del self.sessions[slot]
            self._used = max(0, self._used - 1)

    @property
    def in_use(self):
        with self._lock:
            return self._used

    def status(self):
        """Dict for the ``/granviz/status`` page: slots and each run's rate."""
        with self._lock:
            sessions = list(self.sessions.values())
            out = {"max_sims": self.max_sims, "running": self._used}
        runs = []
        for s in sessions:
            snap = s.buffer.latest()
            if snap is None:
                continue
            runs.append({"status": snap.status, "time": snap.time,
                         "steps_per_s": snap.steps_per_s, "st": snap.st,
                         "n": None if snap.params is None else snap.params.n,
                         "hydro": None if snap.params is None else snap.params.hydro,
                         "restitution": (None if snap.params is None
                                         else snap.params.restitution),
                         "event_cap_hits": snap.n_event_cap_hits,
                         "frames_rendered": s.render.n_rendered,
                         "n_samples": snap.n_samples,
                         "history_mb": s.buffer.nbytes() / 2 ** 20})
        out["runs"] = runs
        return out


class DashboardSession:
    """Simulation, render and analysis threads plus the buffer of one session.

    Parameters
    ----------
    params : sim.SimParams
        First run.
    slots : SimSlots, optional
        Cap to take a slot from; without it the session always starts.
    paused : bool
        Build the run but do not step it yet.
    speed_limit : float or None
        (a/U0) per wall second, None for as fast as possible.
    window_size : (int, int)
        Particle image size, px (of a pipe drawn in one column).
    color_by : {"speed", "density"}
    max_fps : float
        Most particle images per second.
    max_width : int, optional
        Widest particle image of a long pipe's columns, px (default the
        width of ``window_size``).

    Raises
    ------
    RuntimeError
        From :meth:`start` when ``slots`` has no free slot.
    """

    def __init__(self, params, slots=None, *, paused=False, speed_limit=None,
                 window_size=(190, 600), color_by="speed", max_fps=6.0,
                 max_samples=2 ** 17, max_width=None):
        self.buffer = SnapshotBuffer(max_samples=max_samples)
        self.slots = slots
        self._slot = None
        self._params = params
        self._paused = paused
        self._speed_limit = speed_limit
        self.worker = None
        self.render = RenderWorker(self.buffer, window_size=window_size,
                                   color_by=color_by, max_fps=max_fps, max_width=max_width)
        self.analysis = AnalysisWorker(self.buffer)
        self._started = False

    def start(self):
        """Take a slot and start both threads."""
        if self._started:
            return self
        if self.slots is not None:
            slot = self.slots.try_acquire()
            if slot is None:
                raise RuntimeError(
                    f"all {self.slots.max_sims} simulation slots are in use")
            self._slot = slot
            self.slots.sessions[slot] = self
        self.worker = SimWorker(self.buffer, self._params, paused=self._paused,
                                speed_limit=self._speed_limit, on_exit=self._release)
        self.worker.start()
        self.render.start()
        self.analysis.start()
        self._started = True
        return self

    def _release(self):
        slot, self._slot = self._slot, None
        if slot is not None and self.slots is not None:
            self.slots.release(slot)

    @property
    def running(self):
        return self.worker is not None and self.worker.is_alive()

    def threads(self):
        """The session's threads (for tests and the status page)."""
        out = [self.render.thread, self.analysis.thread]
        if self.worker is not None:
            out.extend(self.worker.threads)
        return out

    def stop(self, timeout=10.0):
        """Stop and join the threads; frees the slot. Returns True if all ended."""
        ok = True
        if self.worker is not None:
            ok &= self.worker.stop(timeout)
        if self.render.thread.ident is not None:
            ok &= self.render.stop(timeout)
        if self.analysis.thread.ident is not None:
            ok &= self.analysis.stop(timeout)
        if self.worker is None:
            self._release()
        return ok

    def save(self, path, force=False):
        """Write the current run to the run file ``path``; returns a summary line."""
        if self.worker is None:
            raise RuntimeError("the session has not started a simulation")
        data = self.worker.request_save()
        return write_run_file(path, data, force=force)


def write_run_file(path, data, force=False):
    """Write a :class:`app.worker.SaveData` as a granviz run file (H5MD).

    The file has the layout of :func:`granviz.runs.runner.run_to_file` and
    continues with ``granviz run --resume PATH`` when it holds the run from
    t = 0 (no rows dropped by the dashboard's history cap). Its parameters
    carry the St' in effect at the save; a St' changed during the run is
    therefore not recorded per sample.

    Parameters
    ----------
    path : str or os.PathLike
    data : app.worker.SaveData
    force : bool
        Overwrite an existing file.

    Returns
    -------
    str
        One line: what was written.

    Raises
    ------
    granviz.runs.runfile.RunFileError
        The file exists (without ``force``) or cannot be created.
    """
    from granviz.runs.runfile import RunWriter

    s, f = data.samples, data.frames
    w = RunWriter.create(path, data.params, grid=data.grid, sample_every=data.sample_every,
                         dt_sample=data.dt_sample, position_every=data.position_every,
                         wall_positions=data.wall_positions, t_end=data.time, force=force)
    try:
        for k in range(len(s["index"])):
            w.add_sample(s["step"][k], s["time"][k], s["slab"][k], s["kymo"][k],
                         s["v_bar"][k], s["n_collisions"][k])
        for k in range(len(f["index"])):
            w.add_frame(f["step"][k], f["time"][k], f["positions"][k], f["velocities"][k])
        w.flush(data.state, time=data.time, step=data.step)
    finally:
        w.close(complete=True)
    n = len(s["index"])
    first = float(s["time"][0]) if n else 0.0
    note = "" if first == 0.0 else f" (older samples before t = {first:g} were dropped)"
    st_note = "" if data.params.st == data.initial_st or (
        np.isnan(data.params.st) and np.isnan(data.initial_st)) else \
        f"; St' changed during the run, stored St' = {data.params.st:g}"
    return (f"saved {os.fspath(path)}: t = {data.time:g} a/U0, {n} samples, "
            f"{len(f['index'])} frames{note}{st_note}")
