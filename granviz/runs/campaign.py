"""Campaigns of many runs, each into its own run file, resumable.

Used by ``granviz reproduce`` (:mod:`granviz.paper.reproduce`) and the
sweep (:mod:`granviz.studies.sweep`):

- :class:`RunSpec` names one run: its label, seed, parameters and file;
- :func:`ensure_run` brings one run file to completion (skips a finished
  file, resumes an interrupted one, writes to ``<file>.part`` and renames
  it when complete, so a file without ``.part`` is always a finished run);
- :func:`run_all` does that for many runs in a process pool, with one
  progress bar over the simulated time of all runs.
"""

from __future__ import annotations

import math
import os
import queue as _queue
import signal
import sys
import time as _time
from dataclasses import dataclass

import numpy as np

from granviz.runs.sampling import DT_SAMPLE, SamplingGrid

__all__ = ["RunSpec", "POSITION_EVERY", "FLUSH_EVERY", "file_state", "ensure_run", "run_all"]

#: Simulated time between flushes (and checkpoints) of a run file, a/U0
#: (the sampling grid's default).
FLUSH_EVERY = SamplingGrid().flush_every

#: Interval of stored particle frames in reproduce runs, a/U0.  The analysis
#: needs only the per-sample slab series and kymograph; sparse frames keep a
#: run file of ~8000 a/U0 near 25 MB.
POSITION_EVERY = 15.0


@dataclass(frozen=True)
class RunSpec:
    """One run of a run set.

    Attributes
    ----------
    label : str
        Name of the parameter set (a paper run "a".."e", or a sweep cell).
    seed : int
        Seed of the random initial placement.
    params : sim.SimParams
    path : str
        Final run file; written as ``path + ".part"`` until complete.
    """

    label: str
    seed: int
    params: object
    path: str

    @property
    def key(self):
        """Short unique name, ``<label>/seed<seed>``."""
        return f"{self.label}/seed{self.seed}"


def file_state(path):
    """(params, complete, t_end, checkpoint_time, sampling) of a run file, or None if unreadable."""
    from granviz.runs.runfile import RunFile, RunFileError
    try:
        with RunFile(path) as rf:
            return rf.params, rf.complete, rf.t_end, rf.checkpoint_time, rf.sampling
    except RunFileError:
        return None


def ensure_run(params, t_end, path, *, progress_fn=None, grid=None,
               position_every=POSITION_EVERY, flush_every=FLUSH_EVERY, dt_sample=DT_SAMPLE):
    """Bring the run file ``path`` to a complete run of ``params`` up to ``t_end``.

    - ``path`` complete, same parameters, reaching ``t_end``: nothing to do.
    - ``path`` complete but shorter: it is extended (moved to the partial
      name and resumed to the new ``t_end``).
    - ``path + ".part"`` exists: it is resumed from its last checkpoint (the
      continued trajectory is bitwise the uninterrupted one); if it cannot be
      read or resumed it is started afresh.
    - otherwise a new run is written to ``path + ".part"``.

    A complete partial file is renamed to ``path`` (``os.replace``, atomic on
    one file system), so ``path`` exists only for finished runs.

    Parameters
    ----------
    params : sim.SimParams
    t_end : float
        End time, a/U0.
    path : str or os.PathLike
        Final run file.
    progress_fn : callable, optional
        ``progress_fn(t)`` with the simulated time reached (a/U0), called about
        every 30 a/U0 and at the end.
    grid : granviz.runs.sampling.SamplingGrid, optional
        The sampling grid of a new run; a file on another grid (other slabs
        or bins) is not this run. Default: the paper's grid with the three
        intervals below.
    position_every, flush_every, dt_sample : float
        As in :func:`granviz.runs.runner.run_to_file`, a/U0 (used when
        ``grid`` is None).

    Returns
    -------
    dict
        ``status`` ("skipped", "new", "resumed", "extended" or "interrupted"),
        ``path``, ``t`` (a/U0 reached), ``wall_time`` (s), ``resumed_from``
        (a/U0 or None), ``worker_pid``.

    Raises
    ------
    ValueError
        ``path`` holds a complete run with other parameters or on another
        grid (the message names the file).
    """
    from granviz.runs.runfile import RunFileError
    from granviz.runs.runner import run_to_file

    if grid is None:
        grid = SamplingGrid(dt_sample=dt_sample, position_every=position_every,
                            flush_every=flush_every)

    def same_run(st):
        return (st[0] == params and int(st[4]["n_slabs"]) == grid.n_slabs
                and int(st[4]["n_bins"]) == grid.n_bins)

    final = os.fspath(path)
    part = final + ".part"
    t_end = float(t_end)
    wall0 = _time.perf_counter()
    out = {"path": final, "worker_pid": os.getpid(), "resumed_from": None}
    status = "new"
    state = file_state(final) if os.path.exists(final) else None
    if state is not None:
        fparams, complete, ft_end = state[:3]
        if not same_run(state):
            raise ValueError(f"{final} holds a run with other parameters or on another "
                             f"sampling grid ({fparams}); choose another output directory "
                             "or remove the file")
        if complete and ft_end >= t_end - 1e-9:
            if progress_fn is not None:
                progress_fn(t_end)
            return {**out, "status": "skipped", "t": ft_end,
                    "wall_time": _time.perf_counter() - wall0}
        os.replace(final, part)
        status = "extended"
    elif os.path.exists(final):
        raise ValueError(f"{final} exists but is not a readable run file; remove it")

    resume = False
    if os.path.exists(part):
        pstate = file_state(part)
        if pstate is not None and same_run(pstate) and math.isfinite(pstate[3]):
            resume = True
            status = "resumed" if status == "new" else status

    every = max(1, int(round(grid.flush_every / grid.dt_sample)))

    def callback(sim, i):
        if progress_fn is not None and i % every == 0:
            progress_fn(i * grid.dt_sample)

    kw = dict(grid=grid, progress=False, callback=callback)
    res = None
    if resume:
        try:
            res = run_to_file(params, t_end, part, resume=True, **kw)
        except RunFileError:
            res = None  # damaged checkpoint: start afresh below
    if res is None:
        status = "new"
        res = run_to_file(params, t_end, part, force=True, **kw)
    if progress_fn is not None:
        progress_fn(res.t)
    if res.interrupted:
        status = "interrupted"
    elif res.complete:
        os.replace(part, final)
    return {**out, "status": status, "t": res.t, "resumed_from": res.resumed_from,
            "wall_time": _time.perf_counter() - wall0}


_PROGRESS_QUEUE = None


def _init_worker(q):
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = q
    # one BLAS thread per worker: the pool already fills the cores
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _pool_task(key, params, t_end, path, kw):
    q = _PROGRESS_QUEUE

    def progress(t):
        if q is not None:
            try:
                q.put_nowait((key, float(t)))
            except Exception:  # a full or closed queue must not stop the run
                pass

    return key, ensure_run(params, t_end, path, progress_fn=progress, **kw)


def _start_time(spec):
    """Simulated time already on disk for ``spec`` (for the progress bar)."""
    for p in (spec.path, spec.path + ".part"):
        if os.path.exists(p):
            st = file_state(p)
            if st is not None and st[0] == spec.params:
                return st[2] if (st[1] and p == spec.path) else max(0.0, st[3] if
                                                                    math.isfinite(st[3]) else 0.0)
    return 0.0


def run_all(specs, t_end, workers=2, progress=True, **run_kw):
    """Run every spec to ``t_end`` (skipping finished files), in parallel.

    Parameters
    ----------
    specs : sequence of RunSpec
    t_end : float
        End time of every run, a/U0.
    workers : int
        Processes (>= 1).  With 1 the runs go one after another in this
        process; otherwise a ``spawn`` process pool runs them, and a
        progress queue feeds one bar over the simulated time of all runs.
    progress : bool
        Show the bar (tqdm, on stderr).
    **run_kw
        Passed to :func:`ensure_run`.

    Returns
    -------
    dict
        ``spec.key -> ensure_run result``.

    Raises
    ------
    ValueError
        A file holds a run with other parameters (checked before any run
        starts), or some runs failed (the others are completed first).

    Notes
    -----
    Ctrl-C (SIGINT) reaches the workers too (same process group): each
    stops after its current sample, flushes its checkpoint and returns
    "interrupted"; this function then raises KeyboardInterrupt.  Running
    again resumes from the checkpoints.
    """
    from tqdm.auto import tqdm

    specs = list(specs)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    t_end = float(t_end)
    for s in specs:  # fail before any work rather than after a long run
        st = file_state(s.path) if os.path.exists(s.path) else None
        if st is not None and st[0] != s.params:
            raise ValueError(f"{s.path} holds a run with other parameters ({st[0]}); "
                             "choose another output directory or remove the file")
    done_t = {s.key: min(_start_time(s), t_end) for s in specs}
    bar = tqdm(total=t_end * len(specs), initial=sum(done_t.values()), unit="a/U0",
               file=sys.stderr, disable=not progress, dynamic_ncols=True, smoothing=0.05,
               bar_format="{percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} a/U0 "
                          "[{elapsed}<{remaining}]{postfix}")
    results = {}

    def note(key, t):
        done_t[key] = max(done_t[key], min(float(t), t_end))
        bar.update(sum(done_t.values()) - bar.n)

    def postfix():
        n_done = sum(1 for r in results.values() if r["status"] != "interrupted")
        bar.set_postfix_str(f"runs {n_done}/{len(specs)}")

    errors = {}
    try:
        if workers == 1 or len(specs) <= 1:
            for s in specs:
                try:
                    results[s.key] = ensure_run(s.params, t_end, s.path,
                                                progress_fn=lambda t, k=s.key: note(k, t),
                                                **run_kw)
                except (ValueError, OSError) as exc:
                    errors[s.key] = exc
                    continue
                postfix()
                if results[s.key]["status"] == "interrupted":
                    raise KeyboardInterrupt
        else:
            _run_pool(specs, t_end, workers, note, postfix, results, errors, run_kw)
    finally:
        bar.close()
    if errors:
        key, exc = next(iter(errors.items()))
        raise ValueError(f"{len(errors)} of {len(specs)} runs failed; {key}: "
                         f"{type(exc).__name__}: {exc}")
    return results


def _run_pool(specs, t_end, workers, note, postfix, results, errors, run_kw):
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    interrupted = False
    with ProcessPoolExecutor(max_workers=min(workers, len(specs)), mp_context=ctx,
                             initializer=_init_worker, initargs=(q,)) as pool:
        pending = {pool.submit(_pool_task, s.key, s.params, t_end, s.path, run_kw): s.key
                   for s in specs}
        keys = dict(pending)
        pending = set(pending)
        while pending:
            try:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            except KeyboardInterrupt:
                # the workers got the SIGINT as well and are flushing; collect them
                interrupted = True
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                for f in pending:
                    f.cancel()
                continue
            _drain(q, note)
            for f in done:
                if f.cancelled():
                    continue
                if f.exception() is not None:
                    # one bad run (or a dead worker) must not stop the others
                    errors[keys[f]] = f.exception()
                    continue
                key, res = f.result()
                results[key] = res
                note(key, res["t"])
                if res["status"] == "interrupted":
                    interrupted = True
                postfix()
        _drain(q, note)
    if interrupted:
        raise KeyboardInterrupt


def _drain(q, note):
    while True:
        try:
            key, t = q.get_nowait()
        except _queue.Empty:
            return
        except (EOFError, OSError):
            return
        note(key, t)
