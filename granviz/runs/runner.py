"""The run loop: step a :class:`sim.Simulation`, sample it, write a run file.

:func:`run_to_file` is the loop behind ``granviz run`` (and ``reproduce``,
``sweep`` and the dashboard's save). Loop order, per sample::

    sim.step(sample_every)            # sample_every = round(dt_sample / dt)
    i += 1; t_i = i * dt_sample       # exact multiples of dt_sample
    sample: slab density (n_slabs), V-bar, collisions
    every kymograph_every samples (default every sample): kymograph row (n_bins)
    every position_every samples: positions and velocities
    every flush_every samples (or flush_seconds of wall time, or on SIGINT /
    SIGTERM): write the buffered rows and sim.get_state(), flush HDF5

Without a callback the steps of up to ``grid.max_chunk`` samples (about
``grid.chunk_seconds`` of stepping, never past a flush point) run in one
compiled call (:meth:`sim.Simulation.step_sampled`) and their rows are
computed together (:func:`granviz.runs.sampling.sample_rows`): the same
file, bitwise, as one sample at a time (tested).

Sampling and dt: the observables are sampled every ``sample_every`` steps,
so ``dt_sample / dt`` must be an integer (to 1e-9 relative); otherwise
:func:`granviz.runs.sampling.sampling_plan` raises a ValueError that suggests valid time steps.
Sample i is stored at time ``i * dt_sample`` and step ``i * sample_every``;
the simulation's own clock, a running sum of dt, may differ from that in the
last bits. Particle frames and flushes fall on samples, so a checkpoint is
always a sample instant and a resumed run continues on the same grid.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time as _time
from dataclasses import dataclass

import numpy as np

from granviz.runs.runfile import RunFile, RunFileError, RunWriter
from granviz.runs.sampling import SamplingGrid, n_samples_for, sample_rows

__all__ = ["run_to_file", "RunResult"]

@dataclass(frozen=True)
class RunResult:
    """What :func:`run_to_file` did.

    Attributes
    ----------
    path : str
    params : sim.SimParams
    t : float
        Simulated time reached, a/U0.
    steps : int
        Simulation steps since t = 0 (whole run, resumed parts included).
    steps_this_call : int
    n_samples, n_frames : int
        Rows stored in the file.
    n_collisions : int
        Collisions since t = 0.
    v_bar : float
        Mean of the V-bar series over the samples with t > 0, U0.
    wall_time : float
        Seconds spent in this call.
    interrupted : bool
        Stopped early by SIGINT or SIGTERM (the file is flushed and resumable).
    resumed_from : float or None
        Time of the checkpoint this call continued from.
    complete : bool
        The file reached its end time.
    max_overlap, overlap_median : float
        Deepest overlap at a step end since t = 0 and the median of the
        overlapping pair-steps (``contact="paper"``; :class:`sim.Simulation`), a.
    """

    path: str
    params: object
    t: float
    steps: int
    steps_this_call: int
    n_samples: int
    n_frames: int
    n_collisions: int
    v_bar: float
    wall_time: float
    interrupted: bool
    resumed_from: float | None
    complete: bool
    max_overlap: float = 0.0
    overlap_median: float = 0.0


class _StopFlag:
    """Turn SIGINT/SIGTERM into a flag the loop checks between samples.

    Only in the main thread (signal handlers cannot be set elsewhere, e.g. in
    a Dask worker thread); there the default behaviour stays.
    """

    def __init__(self):
        self.stop = False
        self.signum = None
        self._old = {}

    def _handler(self, signum, frame):
        if self.stop and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now
        self.stop, self.signum = True, signum

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)
        return False


def _progress_bar(enabled, t0, t_end):
    from tqdm import tqdm
    return tqdm(total=float(t_end), initial=float(t0), unit="a/U0", file=sys.stderr,
                disable=not enabled, dynamic_ncols=True, leave=True,
                bar_format="{percentage:3.0f}%|{bar}| t = {n:.1f}/{total:.1f} a/U0 "
                           "[{elapsed}<{remaining}, {rate_fmt}]{postfix}")


def run_to_file(params, t_end, out, *, grid=None, position_every=None, sample_dt=None,
                flush_every=None, flush_seconds=60.0, resume=False, force=False, progress=True,
                n_slabs=None, n_bins=None, slab_rule=None, kymograph_rule=None,
                callback=None):
    """Run a simulation to ``t_end`` and write it to the run file ``out``.

    Parameters
    ----------
    params : sim.SimParams or None
        Parameters of a new run. With ``resume=True`` they may be None (the
        file's are used); if given they must equal the file's.
    t_end : float or None
        End time, a/U0; the run stops at the first sample at or after it.
        With ``resume=True`` None means the end time stored in the file (a
        larger value extends a finished run).
    out : str or os.PathLike
        Run file to write (or, with ``resume=True``, to continue in place).
    grid : granviz.runs.sampling.SamplingGrid, optional
        The sampling grid (default ``SamplingGrid()``: the paper's). The
        keyword arguments below override its fields one by one.
    position_every : float
        Interval of stored positions and velocities, a/U0 (multiple of
        ``sample_dt``). Ignored on resume (the file's is kept).
    sample_dt : float
        Sampling interval of slab density, kymograph, V-bar, a/U0. Must be a
        whole multiple of ``params.dt``. Ignored on resume.
    flush_every : float
        Simulated time between flushes and checkpoints, a/U0 (multiple of
        ``sample_dt``).
    flush_seconds : float
        Also flush when this much wall time passed since the last flush.
    resume : bool
        Continue ``out`` from its checkpoint. The continued trajectory is
        bitwise the one an uninterrupted run would have produced.
    force : bool
        Overwrite an existing ``out`` (new runs only).
    progress : bool
        Show a tqdm bar on stderr (simulated time, rate, time left).
    n_slabs, n_bins : int
        Slabs of the density series (paper: 20 of height 4) and bins of the
        kymograph. Ignored on resume.
    slab_rule, kymograph_rule : {"count", "volume"}
        Density rules of :func:`granviz.analysis.density.slab_density` and
        :func:`granviz.analysis.density.kymograph`. Ignored on resume.
    callback : callable, optional
        ``callback(sim, i)`` after sample ``i`` is taken.

    Returns
    -------
    RunResult

    Raises
    ------
    RunFileError
        ``out`` exists (without ``force``), or cannot be resumed.
    ValueError
        Inconsistent times or parameters (message names the argument).

    Notes
    -----
    SIGINT (Ctrl-C) and SIGTERM stop the loop after the current sample; the
    file is flushed with a checkpoint and closed, and the result has
    ``interrupted=True``. A second SIGINT raises KeyboardInterrupt at once.
    """
    from sim import Simulation
    from sim.linalg import HydroError

    wall0 = _time.perf_counter()
    out = os.fspath(out)
    over = {k: v for k, v in (("dt_sample", sample_dt), ("position_every", position_every),
                              ("flush_every", flush_every), ("n_slabs", n_slabs),
                              ("n_bins", n_bins), ("slab_rule", slab_rule),
                              ("kymograph_rule", kymograph_rule)) if v is not None}
    grid = (SamplingGrid() if grid is None else grid).replace(**over)
    resumed_from = None
    if resume:
        with RunFile(out) as rf:
            stored = rf.params
            sm = rf.sampling
            stored_t_end = rf.t_end
            resumed_from = rf.checkpoint_time
        if params is not None and params != stored:
            raise ValueError(f"params differ from those stored in {out}; pass params=None "
                             "to resume with the stored ones")
        params = stored
        if t_end is None:
            if not math.isfinite(stored_t_end):
                raise ValueError(f"t_end not given and {out} records none")
            t_end = stored_t_end
        dt_s = float(sm["dt_sample"])
        grid = SamplingGrid.from_run_file(
            sm, flush_every=_flush_interval(grid.flush_every, dt_s),
            chunk_seconds=grid.chunk_seconds, max_chunk=grid.max_chunk)
        plan = grid.plan(params.dt)
        if plan.sample_every != int(sm["sample_every"]):
            raise RunFileError(f"{out}: stored sample_every {sm['sample_every']} does not match "
                               f"dt_sample/dt = {plan.sample_every}")
    else:
        if params is None:
            raise ValueError("params must be given for a new run (resume=False)")
        if t_end is None:
            raise ValueError("t_end must be given for a new run")
        plan = grid.plan(params.dt)
    t_end = float(t_end)
    if not (t_end >= 0 and math.isfinite(t_end)):
        raise ValueError(f"t_end must be a finite time >= 0, got {t_end!r}")
    dt_s, m = plan.dt_sample, plan.sample_every
    i_end = n_samples_for(t_end, dt_s)
    lz = float(params.box[2])

    def sample_batch(res, writer, i0):
        """Write samples i0 + 1 ... of a :class:`sim.SampleBatch`."""
        pos, vel = res.positions, res.velocities
        rows = sample_rows(pos[:, :, 2], vel[:, :, 2], res.step, res.n_collisions,
                           i0 + 1, grid, plan, lz, pos, vel)
        writer.add_rows(rows)

    def open_writer():
        if resume:
            writer, state = RunWriter.append(out)
            sim = Simulation.from_state(params, state)
            i = writer.n_samples - 1
            if sim.step_count != i * m:
                writer.close()
                raise RunFileError(f"{out}: checkpoint step {sim.step_count} does not match "
                                   f"its sample {i} (expected step {i * m})")
            if i * dt_s > t_end + 1e-9 * dt_s:
                writer.close()
                raise ValueError(f"t_end = {t_end:g} is before the checkpoint of {out} "
                                 f"at t = {i * dt_s:g}")
            writer.set_t_end(t_end)
            return sim, writer, i
        sim = Simulation(params)
        writer = RunWriter.create(out, params, grid=grid, wall_positions=sim.wall_positions,
                                  t_end=t_end, force=force)
        try:
            sample_batch(sim.current_sample(), writer, -1)
            if callback is not None:
                callback(sim, 0)
            writer.flush(sim.get_state(), time=0.0, step=sim.step_count)
        except BaseException:
            writer.close()
            raise
        return sim, writer, 0

    # The flag covers the set-up too: a Ctrl-C there still ends in a clean file.
    with _StopFlag() as flag:
        sim, writer, i = open_writer()
        step0 = sim.step_count
        bar = _progress_bar(progress, i * dt_s, max(t_end, i * dt_s))
        try:
            last_flush = _time.perf_counter()
            flushed_i = i
            chunk = 1
            while i < i_end and not flag.stop:
                # chunks of samples in one compiled call each, about
                # grid.chunk_seconds long, ending on every flush point; one sample
                # at a time for a callback, which sees every sample's state
                k = 1 if callback is not None else min(
                    chunk, i_end - i, plan.flush_every - i % plan.flush_every)
                t0 = _time.perf_counter()
                try:
                    res = sim.step_sampled(k, m)
                except HydroError as exc:  # the samples before it still go in
                    if exc.samples is not None and len(exc.samples):
                        sample_batch(exc.samples, writer, i)
                    raise
                sample_batch(res, writer, i)
                i += k
                if callback is not None:
                    callback(sim, i)
                per = (_time.perf_counter() - t0) / k
                chunk = int(min(grid.max_chunk, max(1, grid.chunk_seconds / max(per, 1e-9))))
                now = _time.perf_counter()
                if (i % plan.flush_every == 0 or i == i_end or flag.stop
                        or now - last_flush >= flush_seconds):
                    writer.flush(sim.get_state(), time=i * dt_s, step=sim.step_count)
                    flushed_i = i
                    last_flush = now
                    bar.set_postfix_str(f"saved t = {i * dt_s:.1f}", refresh=False)
                bar.update(min(i * dt_s, bar.total) - bar.n)  # the last sample may pass t_end
            if flushed_i != i:
                # a stop signal between the flush test and the loop test:
                # the last samples still get their checkpoint
                writer.flush(sim.get_state(), time=i * dt_s, step=sim.step_count)
            interrupted = flag.stop and i < i_end
            writer.close(complete=(i >= i_end))
        except BaseException:
            writer.close()  # buffered rows go out; the checkpoint stays at the last flush
            raise
        finally:
            bar.close()

    with RunFile(out) as rf:
        vb = rf.v_bar
        times = rf.sample_times
        n_samples, n_frames, complete = rf.n_samples, rf.n_frames, rf.complete
    v_bar = float(np.mean(vb[times > 0])) if np.any(times > 0) else math.nan
    return RunResult(path=out, params=params, t=i * dt_s, steps=sim.step_count,
                     steps_this_call=sim.step_count - step0, n_samples=n_samples,
                     n_frames=n_frames, n_collisions=int(sim.n_collisions), v_bar=v_bar,
                     wall_time=_time.perf_counter() - wall0, interrupted=interrupted,
                     resumed_from=resumed_from, complete=complete,
                     max_overlap=float(sim.max_overlap), overlap_median=sim.overlap_median)


def _flush_interval(flush_every, dt_s):
    """flush_every rounded to whole samples (resume keeps the file's dt_sample)."""
    return max(1, int(round(float(flush_every) / dt_s))) * dt_s

