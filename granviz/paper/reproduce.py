"""Reproduce Table II and Figs. 1-2 of Ichiki (1995) with error bars.

The paper's runs (Table I: (a)-(e), all N spheres in a 6 x 2 x 80 cell) are
run for several seeds each, every run into its own HDF5 run file; each file
is analysed as in the paper (DESIGN.md, "Diagnostics"), and the seeds give
the error bars.  Pieces:

- :func:`plan_runs` names the runs and their files;
- :func:`ensure_run` brings one run file to completion (skips a finished
  file, resumes an interrupted one, writes to ``<file>.part`` and renames
  it when complete, so a file without ``.part`` is always a finished run);
- :func:`run_all` does that for many runs in a process pool, with one
  progress bar over the simulated time of all runs;
- :func:`analyze_run` and :func:`summarize_runs` turn the files into the
  numbers of Table II, mean +- standard error over seeds;
- :func:`compare_with_paper` puts them next to :data:`PAPER_TABLE2`;
- :func:`reproduce` does all of it and writes ``report.html`` and
  ``table2.json``.

Run length
----------
The paper shows the first 6000 a/U0 of each run (Fig. 1) and computes the
spectrum over "the last 16384" samples (sec. 3), which at the sampling
interval 0.3 a/U0 of DESIGN.md is 4915.2 a/U0.  The spectrum must not
contain the transient from the random initial state to the clustered
state; :func:`transient_time` measures that transient on every run and the
report compares it with the start of the spectral record.  The default
length :data:`DEFAULT_T_END` is ``TRANSIENT_ALLOWANCE + 4915.2`` rounded up
to a whole flush interval, and at least 6000 (see the constants).

Error bars
----------
With K >= 2 seeds every quantity is the mean over seeds and its error the
standard error ``std(ddof=1) / sqrt(K)``.  alpha is fitted on each seed's
spectrum over one common range [f_c, f_s] (from the seed means of V_c and
V-bar), via :func:`granviz.analysis.spectra.alpha_with_error` with a list of
records.  With one seed the record is cut into 4 segments instead (the
method of :func:`granviz.analysis.spectra.alpha_with_error`; V_c and V-bar are then
also taken per segment).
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

from granviz.analysis.density import smooth_kymograph

__all__ = [
    "PAPER_TABLE2",
    "PAPER_ALPHA_ERR",
    "RUN_LABELS",
    "QUANTITIES",
    "DT_SAMPLE",
    "N_LAST",
    "KYMO_T_MAX",
    "TRANSIENT_ALLOWANCE",
    "DEFAULT_T_END",
    "RunSpec",
    "default_t_end",
    "plan_runs",
    "ensure_run",
    "run_all",
    "transient_time",
    "smooth_kymograph",
    "analyze_run",
    "summarize_runs",
    "compare_with_paper",
    "build_table2",
    "display_command",
    "reproduce",
    "json_safe",
]

#: Table II of Ichiki (1995): V_c, V-bar in U0; f_c, f_s in units of f0.
PAPER_TABLE2 = {
    "b": {"V_c": 0.12, "V_bar": 0.28, "f_c_over_f0": 8.0, "f_s_over_f0": 350.0,
          "alpha": -1.47},
    "c": {"V_c": 0.21, "V_bar": 0.31, "f_c_over_f0": 13.0, "f_s_over_f0": 380.0,
          "alpha": -1.40},
    "d": {"V_c": 0.18, "V_bar": 0.43, "f_c_over_f0": 11.0, "f_s_over_f0": 510.0,
          "alpha": -1.32},
}
#: The paper's error of alpha, "+- 3 x 10^-2" for every run (Table II).
PAPER_ALPHA_ERR = 0.03

#: Table I runs, in the paper's order.
RUN_LABELS = ("a", "b", "c", "d", "e")
#: Table II columns, in order.
QUANTITIES = ("V_c", "V_bar", "f_c_over_f0", "f_s_over_f0", "alpha")

#: Sampling interval of the slab series, a/U0 (DESIGN.md: Table II's f0 gives 0.29-0.33).
DT_SAMPLE = 0.3
#: Samples of the spectrum ("the last 16384 time series", sec. 3).
N_LAST = 16384
#: Length of the Fig. 1 kymographs, a/U0 ("the first 6000 scaled time").
KYMO_T_MAX = 6000.0
#: Allowance for the initial transient, a/U0.  Measured with
#: :func:`transient_time` on runs (a)-(e) at hydro="sd" (3 seeds of 6420 a/U0
#: at dt = 0.05 and 5 seeds of 7920 at dt = 0.1): the largest was 1040 a/U0
#: (run (c), St' = 100, whose clusters grow slowly; (b) up to 660, (a), (d),
#: (e) up to 410), so 3000 leaves a margin of about 3.  Every reproduction
#: measures it again and the report says if a transient reaches into the
#: spectral record.
TRANSIENT_ALLOWANCE = 3000.0
#: Simulated time between flushes (and checkpoints) of a run file, a/U0
#: (the run loop's default).
FLUSH_EVERY = 300.0
#: Run lengths are rounded up to a multiple of this, a/U0.
T_END_STEP = 30.0
#: Interval of stored particle frames in reproduce runs, a/U0.  The analysis
#: needs only the per-sample slab series and kymograph; sparse frames keep a
#: run file of ~8000 a/U0 near 25 MB.
POSITION_EVERY = 15.0


def default_t_end(transient=TRANSIENT_ALLOWANCE, n_last=N_LAST, dt_sample=DT_SAMPLE):
    """Run length: the transient plus the spectral record, at least 6000 a/U0.

    Returns ``max(6000, transient + n_last * dt_sample)`` rounded up to a
    multiple of :data:`T_END_STEP`, in a/U0.
    """
    t = max(KYMO_T_MAX, float(transient) + n_last * dt_sample)
    return math.ceil(t / T_END_STEP - 1e-9) * T_END_STEP


#: Default run length of ``granviz reproduce``, a/U0 (7920 = 3000 + 4915.2, rounded up).
DEFAULT_T_END = default_t_end()


def json_safe(x):
    """``x`` with NaN -> None, +-inf -> "inf"/"-inf", numpy -> plain Python, for JSON."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return [json_safe(v) for v in x.tolist()]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float):
        if math.isnan(x):
            return None
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
    return x


# ---------------------------------------------------------------------------
# runs and run files
# ---------------------------------------------------------------------------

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


def _parse_runs(runs):
    if isinstance(runs, str):
        runs = [r for r in runs.replace(",", " ").split() if r]
    runs = [str(r).strip().lower() for r in runs]
    # "abc" is shorthand for a, b, c
    runs = [c for r in runs for c in (r if len(r) > 1 and set(r) <= set(RUN_LABELS) else [r])]
    if not runs:
        raise ValueError("runs must name at least one of the paper's runs a, b, c, d, e")
    bad = [r for r in runs if r not in RUN_LABELS]
    if bad:
        raise ValueError(f"runs must be among {', '.join(RUN_LABELS)}, got {', '.join(bad)}")
    return [r for r in RUN_LABELS if r in runs]  # paper order, no duplicates


def plan_runs(out_dir, runs=RUN_LABELS, seeds=3, hydro="sd", dt=None, first_seed=0):
    """The paper's runs at Table I settings, ``seeds`` seeds each.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Directory of the run files.
    runs : str or sequence of str
        Paper runs among "a".."e" (``"a,b,c"`` or ``["a", "b"]``).
    seeds : int
        Seeds per run (>= 1); seeds ``first_seed .. first_seed + seeds - 1``.
    hydro : {"none", "rpy", "sd"}
        Hydrodynamic level (the paper's is "sd").
    dt : float, optional
        Time step, a/U0 (default: SimParams' own); must divide 0.3.
    first_seed : int

    Returns
    -------
    list of RunSpec
        Files ``<out_dir>/<label>_<hydro>_dt<dt>_seed<seed>.h5``.
    """
    from sim import SimParams

    labels = _parse_runs(runs)
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ValueError(f"seeds must be a positive integer, got {seeds!r}")
    over = {"hydro": hydro}
    if dt is not None:
        over["dt"] = dt
    out_dir = os.fspath(out_dir)
    specs = []
    for label in labels:
        for seed in range(int(first_seed), int(first_seed) + int(seeds)):
            params = SimParams.preset(label, seed=seed, **over)
            # dt is in the name so that a changed default never meets an old file
            name = f"{label}_{params.hydro}_dt{params.dt:g}_seed{seed}.h5"
            specs.append(RunSpec(label, seed, params, os.path.join(out_dir, name)))
    return specs


def _file_state(path):
    """(params, complete, t_end, checkpoint_time) of a run file, or None if unreadable."""
    from granviz.runs.runfile import RunFile, RunFileError
    try:
        with RunFile(path) as rf:
            return rf.params, rf.complete, rf.t_end, rf.checkpoint_time
    except RunFileError:
        return None


def ensure_run(params, t_end, path, *, progress_fn=None, position_every=POSITION_EVERY,
               flush_every=FLUSH_EVERY, dt_sample=DT_SAMPLE):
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
    position_every, flush_every, dt_sample : float
        As in :func:`granviz.runs.runner.run_to_file`, a/U0.

    Returns
    -------
    dict
        ``status`` ("skipped", "new", "resumed", "extended" or "interrupted"),
        ``path``, ``t`` (a/U0 reached), ``wall_time`` (s), ``resumed_from``
        (a/U0 or None), ``worker_pid``.

    Raises
    ------
    ValueError
        ``path`` holds a complete run with other parameters (the message
        names the file).
    """
    from granviz.runs.runfile import RunFileError
    from granviz.runs.runner import run_to_file

    final = os.fspath(path)
    part = final + ".part"
    t_end = float(t_end)
    wall0 = _time.perf_counter()
    out = {"path": final, "worker_pid": os.getpid(), "resumed_from": None}
    status = "new"
    state = _file_state(final) if os.path.exists(final) else None
    if state is not None:
        fparams, complete, ft_end, _ = state
        if fparams != params:
            raise ValueError(f"{final} holds a run with other parameters ({fparams}); "
                             "choose another output directory or remove the file")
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
        pstate = _file_state(part)
        if pstate is not None and pstate[0] == params and math.isfinite(pstate[3]):
            resume = True
            status = "resumed" if status == "new" else status

    every = max(1, int(round(flush_every / dt_sample)))

    def callback(sim, i):
        if progress_fn is not None and i % every == 0:
            progress_fn(i * dt_sample)

    kw = dict(position_every=position_every, sample_dt=dt_sample, flush_every=flush_every,
              progress=False, callback=callback)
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


# -- process pool ------------------------------------------------------------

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
            st = _file_state(p)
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
        st = _file_state(s.path) if os.path.exists(s.path) else None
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


# ---------------------------------------------------------------------------
# analysis
# ---------------------------------------------------------------------------

def transient_time(slab_series, v_bar, dt_sample=DT_SAMPLE, smooth=150.0, band=1.0):
    """Time the run takes to leave its random initial state, a/U0.

    Two order parameters are smoothed by a running mean over ``smooth``
    a/U0: the variance of the slab densities across slabs (grows as
    clusters form) and the mean settling speed V-bar (relaxes on the time
    scale St').  For each, the steady state is the second half of the
    record: its mean ``m`` and the standard deviation ``s`` of the smoothed
    curve there.  The transient of that order parameter ends at the centre
    of the first window whose smoothed value lies within ``band * s`` of
    ``m`` (0 if the first window already does).  The larger of the two
    times is returned.  The clustered states fluctuate slowly (a cluster
    returns every Lz / V_c ~ 400-900 a/U0), so this is a rough measure, good
    to a few hundred a/U0.

    Parameters
    ----------
    slab_series : array_like, shape (T, n_slabs)
        Slab densities, sampled every ``dt_sample``, from t = 0.
    v_bar : array_like, shape (T,)
        Mean downward speed per sample, U0.
    dt_sample : float
        Sampling interval, a/U0.
    smooth : float
        Running-mean window, a/U0.
    band : float
        Half width of the steady band in units of ``s`` (> 0).

    Returns
    -------
    float
        Transient time, a/U0.
    """
    s = np.asarray(slab_series, dtype=float)
    vb = np.asarray(v_bar, dtype=float)
    if s.ndim != 2 or vb.shape != (s.shape[0],):
        raise ValueError(f"slab_series must be (T, n_slabs) and v_bar (T,), got {s.shape} "
                         f"and {vb.shape}")
    if not band > 0:
        raise ValueError(f"band must be positive, got {band!r}")
    w = max(1, int(round(smooth / dt_sample)))
    if s.shape[0] < 2 * w + 2:
        raise ValueError(f"slab_series has {s.shape[0]} samples; transient_time needs at "
                         f"least {2 * w + 2} (twice the smoothing window)")
    out = 0.0
    for q in (s.var(axis=1), vb):
        qs = np.convolve(q, np.ones(w) / w, mode="valid")
        m = float(np.mean(q[q.size // 2:]))
        # floor: a constant series (V-bar of run (e)) has s = 0 up to rounding
        tol = max(band * float(np.std(qs[qs.size // 2:])), 1e-9 * float(np.max(np.abs(q))))
        inside = np.nonzero(np.abs(qs - m) <= tol)[0]
        i = int(inside[0]) if inside.size else qs.size - 1
        if i > 0:
            out = max(out, (i + 0.5 * (w - 1)) * dt_sample)
    return float(out)


def _choose_n_last(n_samples, n_last):
    if n_last is not None:
        n_last = int(n_last)
        if n_last < 16 or n_last % 2:
            raise ValueError(f"n_last must be even and >= 16, got {n_last}")
        if n_last > n_samples:
            raise ValueError(f"n_last = {n_last} but the run holds {n_samples} samples")
        return n_last
    if n_samples >= N_LAST:
        return N_LAST
    if n_samples < 64:
        raise ValueError(f"the run holds {n_samples} samples; at least 64 are needed")
    return 1 << (int(n_samples).bit_length() - 1)


def analyze_run(path, t_end=None, n_last=None, window="triangular", kymo_t_max=None,
                vc_bin=None):
    """Everything Table II needs from one run file.

    Parameters
    ----------
    path : str or os.PathLike
    t_end : float, optional
        Use only samples with t <= t_end (a/U0); default all.
    n_last : int, optional
        Samples of the spectral record; default 16384, or for a shorter run
        the largest power of two it holds (then f0 is not the paper's).
    window : str
        Data window (:func:`granviz.analysis.spectra.window`).
    kymo_t_max : float, optional
        Also return the kymograph of ``t <= kymo_t_max`` (for Fig. 1).
    vc_bin : float, optional
        Height (a) over which the kymograph is smoothed before V_c is
        measured (default: the slab height, as in
        :func:`granviz.analysis.spectra.analyze_series`).

    Returns
    -------
    dict
        ``params`` (SimParams), ``n_samples``, ``n_last``, ``dt_sample``,
        ``lz``, ``slab_height``, ``t_last`` (a/U0 of the last sample),
        ``t_spectrum_start`` (a/U0 of the first spectral sample),
        ``transient`` (:func:`transient_time`, a/U0, NaN if too short);
        the :func:`granviz.analysis.spectra.analyze_series` results ``V_c``, ``V_bar``,
        ``f_c_over_f0``, ``f_s_over_f0``, ``alpha``, ``alpha_err`` (4
        segments), ``alpha_full``, ``note``; ``vc_bin`` (a, as used),
        ``kymo_bin`` (a), ``V_c_unsmoothed`` (V_c on the kymograph's own
        bins, no smoothing); the arrays ``slab`` (n_last,
        n_slabs), ``slab_volume`` (same, volume rule from the kymograph, or
        None), ``kymo`` (n_last, n_bins), ``v_bar`` (n_last,); and
        ``kymo_fig``/``t_fig`` when ``kymo_t_max`` is given.
    """
    from granviz.analysis.density import cluster_speed
    from granviz.runs.runfile import open_run
    from granviz.analysis.spectra import analyze_series

    with open_run(path) as rf:
        params = rf.params
        sm = rf.sampling
        times = rf.sample_times
        keep = times <= (np.inf if t_end is None else float(t_end) + 1e-9)
        n_samples = int(np.count_nonzero(keep))
        slab_all = rf.slab_density[:n_samples]
        kymo_all = rf.kymograph[:n_samples]
        vb_all = rf.v_bar[:n_samples]
        dt_s = rf.dt_sample
    times = times[:n_samples]
    n = _choose_n_last(n_samples, n_last)
    lz = float(params.box[2])
    n_slabs, n_bins = int(sm["n_slabs"]), int(sm["n_bins"])
    slab_h = lz / n_slabs
    slab, kymo, vb = slab_all[-n:], kymo_all[-n:], vb_all[-n:]
    vc_bin = slab_h if vc_bin is None else vc_bin
    res = analyze_series(slab, kymo, -vb[:, None], lz, dt_s, slab_height=slab_h, n_last=n,
                         window=window, kymo_input="kymograph", vc_bin=vc_bin)
    slab_volume = None
    if sm["kymograph_rule"] == "volume" and n_bins % n_slabs == 0:
        # volume in a slab is the sum of the volumes in its kymograph bins
        # (the cap integrals telescope), so the volume-rule series is exact
        slab_volume = kymo.reshape(n, n_slabs, n_bins // n_slabs).sum(axis=2)
    try:
        tr = transient_time(slab_all, vb_all, dt_s)
    except ValueError:
        tr = math.nan
    out = {"path": os.fspath(path), "params": params, "n_samples": n_samples, "n_last": n,
           "dt_sample": dt_s, "lz": lz, "slab_height": slab_h, "t_last": float(times[-1]),
           "t_spectrum_start": float(times[-n]), "transient": tr,
           "slab_rule": sm["slab_rule"], "kymograph_rule": sm["kymograph_rule"],
           "slab": slab, "slab_volume": slab_volume, "kymo": kymo, "v_bar": vb,
           "vc_bin": float(vc_bin), "kymo_bin": lz / n_bins,
           "V_c_unsmoothed": cluster_speed(kymo, lz / n_bins, dt_s)}
    for k in ("V_c", "V_bar", "f_c_over_f0", "f_s_over_f0", "alpha", "alpha_err",
              "alpha_full", "note"):
        out[k] = res[k]
    if kymo_t_max is not None:
        sel = times <= float(kymo_t_max) + 1e-9
        out["kymo_fig"], out["t_fig"] = kymo_all[sel], times[sel]
    return out


def _stat(values, method):
    v = np.asarray(values, dtype=float)
    good = v[np.isfinite(v)]
    mean = float(good.mean()) if good.size else math.nan
    err = float(good.std(ddof=1) / math.sqrt(good.size)) if good.size >= 2 else math.nan
    return {"mean": mean, "err": err, "values": v.tolist(), "n": int(good.size),
            "method": method}


def _segments(x, k):
    n = (x.shape[0] // k) & ~1
    return [x[i * n:(i + 1) * n] for i in range(k)]


def _alpha_over(pieces, dt_s, lo, hi, window, scale=1.0):
    """alpha of each piece over [lo, hi] (units of the full record's f0)."""
    from granviz.analysis.spectra import fit_alpha, slab_spectrum
    out = []
    for x in pieces:
        f, S = slab_spectrum(x, dt_s, x.shape[0] - x.shape[0] % 2, window)
        try:
            out.append(fit_alpha(f, S, lo / scale, hi / scale).alpha)
        except ValueError:
            out.append(math.nan)
    return out


def summarize_runs(analyses, window="triangular", n_segments=4):
    """Table II numbers of one parameter set from its seeds' analyses.

    Parameters
    ----------
    analyses : list of dict
        :func:`analyze_run` results of the seeds of one run (same params
        but the seed, same ``n_last``).
    window : str
        Data window of the spectra.
    n_segments : int
        Segments of the single record when there is only one seed.

    Returns
    -------
    dict
        For each of :data:`QUANTITIES` a dict ``mean``, ``err`` (standard
        error), ``values`` (per seed, or per segment), ``n``, ``method``
        ("seeds" or "segments"); ``alpha_full`` (fit to the seed-averaged
        spectrum), ``fit_range_over_f0``, ``spectrum`` (``f_over_f0``,
        ``S``, ``fit`` for Fig. 2), ``sensitivity`` (other analysis choices
        on the same data: alpha with the volume density rule, the cubic
        Parzen window, other fits; V_c on the unsmoothed kymograph and
        alpha from its f_c),
        ``transient`` (per seed, a/U0), ``t_spectrum_start``, ``note``.
    """
    from granviz.analysis.density import cluster_speed
    from granviz.analysis.spectra import alpha_with_error, fit_alpha, slab_spectrum

    if not analyses:
        raise ValueError("analyses is empty")
    a0 = analyses[0]
    n, dt_s, lz, h = a0["n_last"], a0["dt_sample"], a0["lz"], a0["slab_height"]
    if any(a["n_last"] != n for a in analyses):
        raise ValueError("analyses have different n_last; analyse all seeds alike")
    f0 = 1.0 / (n * dt_s)
    k = len(analyses)
    if k >= 2:
        method = "seeds"
        vc = [a["V_c"] for a in analyses]
        vb = [a["V_bar"] for a in analyses]
        pieces = {"count": [a["slab"] for a in analyses]}
        if all(a["slab_volume"] is not None for a in analyses):
            pieces["volume"] = [a["slab_volume"] for a in analyses]
        scale = 1.0
    else:
        method = "segments"
        kymo_seg = _segments(a0["kymo"], n_segments)
        # the same smoothing as the per-seed V_c of analyze_run
        vc = [cluster_speed(smooth_kymograph(kk, a0["kymo_bin"], a0["vc_bin"]),
                            a0["kymo_bin"], dt_s) for kk in kymo_seg]
        vb = [float(np.mean(v)) for v in _segments(a0["v_bar"], n_segments)]
        pieces = {"count": _segments(a0["slab"], n_segments)}
        if a0["slab_volume"] is not None:
            pieces["volume"] = _segments(a0["slab_volume"], n_segments)
        scale = n / pieces["count"][0].shape[0]
    out = {"label": None, "n_seeds": k, "seeds": [int(a["params"].seed) for a in analyses],
           "n_last": n, "f0": f0, "dt_sample": dt_s}
    out["V_c"] = _stat(vc, method)
    out["V_bar"] = _stat(vb, method)
    out["f_c_over_f0"] = _stat(np.asarray(vc, float) / lz / f0, method)
    out["f_s_over_f0"] = _stat(np.asarray(vb, float) / h / f0, method)
    f_c0, f_s0 = out["f_c_over_f0"]["mean"], out["f_s_over_f0"]["mean"]
    lo, hi = max(f_c0, 1.0) if np.isfinite(f_c0) else math.nan, min(f_s0, n / 2)

    # the seed-averaged spectrum: Fig. 2 and the paper's single-spectrum fit
    spectra = [slab_spectrum(a["slab"], dt_s, n, window) for a in analyses]
    f_full = spectra[0][0]
    S_full = np.mean([S for _, S in spectra], axis=0)
    out["spectrum"] = {"f_over_f0": f_full, "S": S_full, "fit": None}
    # per-seed notes of analyze_series concern its own 4-segment fit, not this table
    notes = []
    alpha_vals = [math.nan] * (k if k >= 2 else n_segments)
    out["alpha_full"] = math.nan
    out["sensitivity"] = {}
    if not (np.isfinite(f_c0) and f_c0 > 0):
        notes.append("no downward-moving density pattern: no power-law range, alpha not fitted")
    elif not lo < hi:
        notes.append(f"empty fit range f/f0 = {lo:.3g} .. {hi:.3g}")
    else:
        alpha_vals = _alpha_over(pieces["count"], dt_s, lo, hi, window, scale)
        try:
            fit = fit_alpha(f_full, S_full, lo, hi)
            out["alpha_full"] = fit.alpha
            mean_alpha = float(np.nanmean(alpha_vals)) if np.any(np.isfinite(alpha_vals)) \
                else fit.alpha
            # the Fig. 2 line: slope of the table, through the binned points
            icpt = float(np.mean(fit.log_S - mean_alpha * fit.log_f))
            out["spectrum"]["fit"] = {"alpha": mean_alpha, "alpha_err": math.nan,
                                      "intercept": icpt, "f_lo": lo, "f_hi": hi}
        except ValueError as exc:
            notes.append(f"alpha not fitted: {exc}")
        if "volume" in pieces:
            out["sensitivity"]["alpha_volume_rule"] = _stat(
                _alpha_over(pieces["volume"], dt_s, lo, hi, window, scale), method)
        out["sensitivity"]["alpha_parzen_cubic"] = _stat(
            _alpha_over(pieces["count"], dt_s, lo, hi, "parzen-cubic", scale), method)
        if 2.0 * lo < hi:
            # the fit starts on the cluster's own spectral peak at f_c; from 2 f_c it
            # does not (run (c) has a sharp peak there)
            out["sensitivity"]["alpha_from_2fc"] = _stat(
                _alpha_over(pieces["count"], dt_s, 2.0 * lo, hi, window, scale), method)
        out["sensitivity"]["alpha_unbinned"] = _stat(
            [_alpha_unbinned(x, dt_s, lo / scale, hi / scale, window)
             for x in pieces["count"]], method)
        if k >= 2:
            # cross-check of the error bar: the mean of 4 segments of each seed
            seg = []
            for a in analyses:
                try:
                    seg.append(alpha_with_error(a["slab"], dt_s, lo, hi, n_segments=n_segments,
                                                n_last=n, window=window)["alpha"])
                except ValueError:  # too few frequencies in a segment's range
                    pass
            if len(seg) >= 2:
                out["sensitivity"]["alpha_mean_of_segments"] = _stat(seg, "seeds")
    _unsmoothed_v_c(out, analyses, method, n_segments, lz, dt_s, f0, hi, window, scale, pieces)
    out["alpha"] = _stat(alpha_vals, method)
    if out["spectrum"]["fit"] is not None:
        out["spectrum"]["fit"]["alpha_err"] = out["alpha"]["err"]
    out["fit_range_over_f0"] = [lo, hi]
    out["transient"] = [float(a["transient"]) for a in analyses]
    out["t_spectrum_start"] = min(a["t_spectrum_start"] for a in analyses)
    if any(np.isfinite(t) and t > out["t_spectrum_start"] for t in out["transient"]):
        notes.append(f"a measured transient ({max(out['transient']):.0f} a/U0) reaches into "
                     f"the spectral record (from t = {out['t_spectrum_start']:.0f}); "
                     "run longer")
    out["note"] = "; ".join(notes)
    return out


def _alpha_unbinned(x, dt_s, lo, hi, window):
    """Slope of an ordinary least-squares line through every periodogram point
    in [lo, hi] (no log binning: high frequencies, being many, dominate)."""
    from granviz.analysis.spectra import slab_spectrum
    f, S = slab_spectrum(x, dt_s, x.shape[0] - x.shape[0] % 2, window)
    sel = (f >= lo) & (f <= hi) & (S > 0)
    if np.count_nonzero(sel) < 3:
        return math.nan
    return float(np.polyfit(np.log10(f[sel]), np.log10(S[sel]), 1)[0])


def _unsmoothed_v_c(out, analyses, method, n_segments, lz, dt_s, f0, hi, window, scale,
                    pieces):
    """V_c on the kymograph's own bins (no smoothing), and alpha over that f_c.

    The Table II V_c is measured on the kymograph smoothed over the slab
    height (:func:`smooth_kymograph`).  Without it the 1 a bins resolve
    single spheres; in weak, unsteady waves (run (d)) the profile
    correlation of :func:`granviz.analysis.density.cluster_speed_detail` then falls
    below its threshold within ~25 a/U0 and V_c follows the spheres
    (~V-bar).  This variant shows how much the choice matters.
    """
    from granviz.analysis.density import cluster_speed

    a0 = analyses[0]
    if method == "seeds":
        vc = [a["V_c_unsmoothed"] for a in analyses]
    else:
        vc = [cluster_speed(kk, a0["kymo_bin"], dt_s)
              for kk in _segments(a0["kymo"], n_segments)]
    st = _stat(vc, method)
    out["sensitivity"]["V_c_unsmoothed"] = st
    f_c0 = st["mean"] / lz / f0
    if np.isfinite(f_c0) and max(f_c0, 1.0) < hi:
        out["sensitivity"]["alpha_unsmoothed_V_c"] = _stat(
            _alpha_over(pieces["count"], dt_s, max(f_c0, 1.0), hi, window, scale), method)
        out["sensitivity"]["alpha_unsmoothed_V_c"]["fit_range_over_f0"] = [max(f_c0, 1.0), hi]


def compare_with_paper(runs, paper=PAPER_TABLE2, paper_alpha_err=PAPER_ALPHA_ERR):
    """Ours against the paper's Table II, quantity by quantity.

    Parameters
    ----------
    runs : dict
        ``label -> summary`` where a summary holds, for each quantity of
        :data:`QUANTITIES`, a dict with ``mean`` and ``err`` (as
        :func:`summarize_runs` gives).
    paper : dict
        ``label -> {quantity: value}`` (default :data:`PAPER_TABLE2`).
    paper_alpha_err : float
        The paper's error of alpha (Table II: 0.03).

    Returns
    -------
    dict
        ``label -> quantity -> {"paper", "paper_err", "ours", "err", "diff",
        "rel", "n_sigma", "seed_std", "z_single"}`` for the labels in both:
        ``diff = ours - paper``, ``rel = diff / |paper|``, ``n_sigma = diff /
        sqrt(err^2 + paper_err^2)`` (only the paper's alpha has an error; NaN
        when neither error is known); ``seed_std = err sqrt(n)`` is the
        scatter of one run among our ``n`` seeds (when the summary gives
        ``n``) and ``z_single = diff / sqrt(seed_std^2 + paper_err^2)``: the
        paper's numbers are single runs, so this says how unusual the paper's
        run would be among ours.
    """
    out = {}
    for label in paper:
        if label not in runs:
            continue
        rows = {}
        for q in QUANTITIES:
            p = float(paper[label][q])
            pe = paper_alpha_err if q == "alpha" else math.nan
            ours = float(runs[label][q]["mean"])
            err = float(runs[label][q]["err"])
            diff = ours - p
            sig = math.sqrt(sum(e * e for e in (err, pe) if np.isfinite(e))) \
                if (np.isfinite(err) or np.isfinite(pe)) else math.nan
            # the paper's numbers come from one run each: how far out would it lie
            # among our single runs (seed-to-seed standard deviation)?
            n = runs[label][q].get("n", 0) or 0
            sd = err * math.sqrt(n) if (n >= 2 and np.isfinite(err)) else math.nan
            sig1 = math.sqrt(sd * sd + (pe * pe if np.isfinite(pe) else 0.0)) \
                if np.isfinite(sd) else math.nan
            rows[q] = {"paper": p, "paper_err": pe, "ours": ours, "err": err, "diff": diff,
                       "rel": diff / abs(p) if p != 0 else math.nan,
                       "n_sigma": diff / sig if (np.isfinite(sig) and sig > 0) else math.nan,
                       "seed_std": sd,
                       "z_single": diff / sig1 if (np.isfinite(sig1) and sig1 > 0)
                       else math.nan}
        out[label] = rows
    return out


def build_table2(specs, t_end=None, n_last=None, window="triangular", with_figures=True,
                 vc_bin=None):
    """Analyse finished run files and assemble the table and the figures.

    Parameters
    ----------
    specs : sequence of RunSpec
        Their files must be complete.
    t_end : float, optional
        Analyse samples up to this time (a/U0).
    n_last : int, optional
        Spectral record length (default 16384, or the largest power of two
        every run holds).
    window : str
    with_figures : bool
        Also return PNG bytes of the Fig. 1 and Fig. 2 analogues.
    vc_bin : float, optional
        Smoothing height of the kymograph for V_c, a (default: the slab
        height; see :func:`analyze_run`).

    Returns
    -------
    table : dict
        JSON-able (after :func:`json_safe`) table: ``settings``, ``paper``,
        ``runs`` (label -> :func:`summarize_runs` without arrays),
        ``comparison`` (:func:`compare_with_paper`), ``paper_setting``
        (True when n_last = 16384 and every run reaches 6000 a/U0).
    figures : dict
        ``"fig1"``, ``"fig2"``: PNG bytes (empty dict without figures).
    """
    from granviz.runs.runfile import open_run

    specs = list(specs)
    if not specs:
        raise ValueError("specs is empty")
    if n_last is None:
        counts = []
        for s in specs:
            with open_run(s.path) as rf:
                t = rf.sample_times
            counts.append(int(np.count_nonzero(t <= (np.inf if t_end is None else t_end + 1e-9))))
        n_last = _choose_n_last(min(counts), None)
    by_label = {}
    for s in specs:
        by_label.setdefault(s.label, []).append(s)
    analyses, summaries = {}, {}
    for label, group in by_label.items():
        fig_kymo = with_figures and label in ("a", "b", "c")
        analyses[label] = [analyze_run(s.path, t_end=t_end, n_last=n_last, window=window,
                                       kymo_t_max=KYMO_T_MAX if (fig_kymo and i == 0) else None,
                                       vc_bin=vc_bin)
                           for i, s in enumerate(group)]
        summ = summarize_runs(analyses[label], window=window)
        p = group[0].params
        summ.update(label=label, st=p.st, n=p.n, hydro=p.hydro, box=list(p.box), dt=p.dt,
                    t_end=analyses[label][0]["t_last"],
                    files=[os.path.basename(s.path) for s in group])
        summaries[label] = summ
    a_any = next(iter(analyses.values()))[0]
    settings = {
        "runs": list(by_label), "seeds_per_run": {k: len(v) for k, v in by_label.items()},
        "hydro": specs[0].params.hydro, "dt": specs[0].params.dt,
        "box": list(specs[0].params.box), "t_end": min(s["t_end"] for s in summaries.values()),
        "dt_sample": a_any["dt_sample"], "n_last": n_last,
        "f0": 1.0 / (n_last * a_any["dt_sample"]),
        "n_slabs": int(round(a_any["lz"] / a_any["slab_height"])),
        "slab_height": a_any["slab_height"], "slab_rule": a_any["slab_rule"],
        "kymograph_rule": a_any["kymograph_rule"], "window": window,
        "kymograph_bin": a_any["kymo_bin"], "vc_bin": a_any["vc_bin"],
        "transient_allowance": TRANSIENT_ALLOWANCE,
        "error": "standard error over seeds (std/sqrt(K)); with one seed, over 4 segments",
    }
    from granviz import __version__
    settings["granviz_version"] = __version__
    paper_setting = (n_last == N_LAST and settings["t_end"] >= KYMO_T_MAX - 1e-9
                     and settings["hydro"] == "sd")
    runs_json = {}
    for label, s in summaries.items():
        runs_json[label] = {k: v for k, v in s.items() if k != "spectrum"}
        runs_json[label]["fit_line"] = s["spectrum"]["fit"]
    table = {"schema": "granviz.table2", "schema_version": 1, "settings": settings,
             "paper_setting": bool(paper_setting),
             "paper": {k: {**v, "alpha_err": PAPER_ALPHA_ERR} for k, v in PAPER_TABLE2.items()},
             "runs": runs_json, "comparison": compare_with_paper(summaries)}
    figures = {}
    if with_figures:
        figures = _figures(analyses, summaries)
    return table, figures


def _figures(analyses, summaries):
    from granviz.render.figures import fig1_kymographs, fig2_spectra, fig_to_png_bytes

    out = {}
    k_runs = []
    for label in ("a", "b", "c"):
        if label in analyses and "kymo_fig" in analyses[label][0]:
            a = analyses[label][0]
            st = a["params"].st
            k_runs.append((f"({label}) St' = {st:g}, seed {a['params'].seed}", a["kymo_fig"],
                           a["t_fig"], a["lz"]))
    if k_runs:
        fig = fig1_kymographs(k_runs, t_max=KYMO_T_MAX)
        fig.suptitle("Density along z against time, first 6000 a/U0 (dark = dense)")
        out["fig1"] = fig_to_png_bytes(fig)
    s_runs = []
    for label in ("b", "c", "d", "e"):
        if label not in summaries:
            continue
        s = summaries[label]
        sp = s["spectrum"]
        fc, fs = s["f_c_over_f0"]["mean"], s["f_s_over_f0"]["mean"]
        s_runs.append((label, sp["f_over_f0"], sp["S"], sp["fit"],
                       fc if np.isfinite(fc) and fc > 0 else None,
                       fs if np.isfinite(fs) and fs > 0 else None))
    if s_runs:
        fig = fig2_spectra(s_runs)
        n_seeds = max(summaries[r[0]]["n_seeds"] for r in s_runs)
        fig.axes[0].set_title(f"Slab-density spectra (mean of {n_seeds} seed(s)); "
                              "dashed: fit; arrows: f_c, f_s", fontsize=9)
        out["fig2"] = fig_to_png_bytes(fig)
    return out


def display_command(command, out_dir):
    """``command`` with the output directory shown as ``DIR``.

    A result written for others (``table2.md``, the report) must not carry
    this machine's paths; every word of ``command`` that names ``out_dir``
    (as given, absolute or resolved) becomes ``DIR``.

    Parameters
    ----------
    command : str
        A shell command line.
    out_dir : str or os.PathLike

    Returns
    -------
    str
    """
    import shlex

    d = os.fspath(out_dir)
    names = {os.path.normpath(x) for x in (d, os.path.abspath(d), os.path.realpath(d))}
    try:
        words = shlex.split(command)
    except ValueError:  # unbalanced quotes: leave the text alone but for the plain path
        return command.replace(os.path.abspath(d), "DIR")
    out = []
    for w in words:
        if w and os.path.normpath(w) in names:
            out.append("DIR")
        elif w.startswith("--out=") and os.path.normpath(w[6:]) in names:
            out.append("--out=DIR")
        else:
            out.append(shlex.quote(w))
    return " ".join(out)


def reproduce(out_dir, runs=RUN_LABELS, seeds=3, t_end=None, workers=2, hydro="sd", dt=None,
              n_last=None, progress=True, window="triangular", commands=None):
    """Run the paper's runs (skipping finished ones), analyse them, write the report.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Directory for the run files, ``report.html`` and ``table2.json``
        (created if missing).
    runs : str or sequence of str
        Paper runs among "a".."e".
    seeds : int
        Seeds per run.
    t_end : float, optional
        Run length, a/U0 (default :data:`DEFAULT_T_END`).
    workers : int
        Parallel processes.
    hydro : {"none", "rpy", "sd"}
    dt : float, optional
        Time step, a/U0.
    n_last : int, optional
        Spectral record (default 16384 when the runs are long enough).
    progress : bool
    window : str
        Data window of the spectra.
    commands : list of str, optional
        Command lines quoted in the report and in ``table2.md``.  They are
        meant to be copied to another machine, so ``out_dir`` in them is
        shown as ``DIR`` (:func:`display_command`).

    Also writes ``table2.md`` (:func:`granviz.paper.report.table2_markdown`),
    ``fig1_kymographs.png`` and ``fig2_spectra.png`` to ``out_dir``.

    Returns
    -------
    dict
        ``table`` (as written to table2.json, not yet :func:`json_safe`),
        ``report`` and ``table_path`` (paths), ``results`` (:func:`run_all`).
    """
    import json

    from granviz.paper.report import write_report

    commands = [display_command(c, out_dir) for c in commands] if commands else None
    t_end = DEFAULT_T_END if t_end is None else float(t_end)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be a positive time, got {t_end!r}")
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    specs = plan_runs(out_dir, runs=runs, seeds=seeds, hydro=hydro, dt=dt)
    results = run_all(specs, t_end, workers=workers, progress=progress)
    table, figures = build_table2(specs, t_end=t_end, n_last=n_last, window=window)
    # wall time of the runs simulated in this call (skipped ones cost nothing)
    table["settings"]["wall_time_this_call_s"] = {
        k: r["wall_time"] for k, r in results.items() if r["status"] != "skipped"}
    table_path = os.path.join(out_dir, "table2.json")
    with open(table_path + ".tmp", "w") as fh:
        json.dump(json_safe(table), fh, indent=1, allow_nan=False)
    os.replace(table_path + ".tmp", table_path)
    from granviz.paper.report import table2_markdown
    md = table2_markdown(table)
    if commands:
        md += "\nCommands:\n\n" + "\n".join(f"    {c}" for c in commands) + "\n"
    _write(os.path.join(out_dir, "table2.md"), md.encode("utf-8"))
    for key, name in (("fig1", "fig1_kymographs.png"), ("fig2", "fig2_spectra.png")):
        if key in figures:
            _write(os.path.join(out_dir, name), figures[key])
    report = os.path.join(out_dir, "report.html")
    write_report(report, table, figures, commands=commands)
    return {"table": table, "report": report, "table_path": table_path, "results": results}


def _write(path, data):
    with open(path + ".tmp", "wb") as fh:
        fh.write(data)
    os.replace(path + ".tmp", path)
