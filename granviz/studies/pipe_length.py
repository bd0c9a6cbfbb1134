"""The pipe-length study: does the low-frequency knee come from the periodic cell?

Ichiki (1995) ends by asking whether the low-frequency end of the
1/f^alpha range of the slab spectrum "may be due to the limit of system
size or the periodicity".  This study runs the paper's density, N =
0.375 Lz spheres in a 6 x 2 x Lz cell, for several pipe lengths Lz and
St' values, and asks whether the knee of the spectrum moves as 1/Lz (the
period sets it) or settles at an Lz-independent value (an intrinsic
cluster length).

Runs.  Every (St', Lz, seed) is one task on a Dask cluster and one run
file ``<out>/st<St'>_lz<Lz>_seed<seed>.h5``, designed like
:mod:`granviz.studies.sweep`: written as ``<file>.part`` and renamed
when complete (a file without ``.part`` is a finished run, skipped on a
rerun); a partial file is resumed from its last checkpoint; a lock file
keeps two tasks off one file; tasks lost with a worker are resubmitted.
The sampling grid keeps the paper's slab height of 4 a (``n_slabs = Lz /
4``, so f_s = V-bar / 4a keeps its meaning) and kymograph bins of 1 a
(``n_bins = Lz``) at every sample of 0.3 a/U0; particle frames are kept
every ``position_every = 15 Lz / 80`` a/U0 (the reproduce runs' 15 a/U0 at
Lz = 80), so the frames of a run of fixed duration take the same space
at every Lz.

Record length.  The spectral record must resolve the low-frequency end:
``f0 = 1 / T_rec <= f_c / f0_factor`` with ``f_c = V_c / Lz`` (the return
frequency of a cluster), i.e. ``T_rec >= f0_factor Lz / V_c``.  V_c is not
known before the run, so the record is planned from a guess (the Lz = 80
values of Table II, measured: 0.089 at St' = 10, 0.211 at St' = 100) and
checked afterwards with the measured V_c (``f_c_over_f0`` per run).  A run
lasts ``t_skip + T_rec``; its first ``t_skip`` a/U0 (the transient from the
random start) are not analysed.

Analysis of one run (:func:`analyze_pipe_run`), over the samples after
``t_skip``: V-bar (mean downward speed), V_c (kymograph smoothed over the
4 a slab height, :func:`granviz.analysis.density.cluster_speed`), the
slab-averaged spectrum (:func:`granviz.analysis.spectra.slab_spectrum`,
triangular window), alpha over [f_c, f_s]
(:func:`granviz.analysis.spectra.fit_alpha`), the knee of the spectrum over
[f0, f_s] (:func:`granviz.analysis.knee.fit_knee`) and the dense bands.

Dense bands.  A kymograph row, smoothed over 4 a along z (periodic), is
dense where it exceeds ``band_factor`` (1.5) times the mean density; a
band is a maximal periodic run of dense bins at least 4 a long.  The
bands per row are averaged over rows; the study reports them per pipe
and per 80 a of pipe (comparable across Lz).

Over seeds.  Every quantity of a (St', Lz) cell is the mean and standard
error over seeds (:func:`granviz.paper.table2.seed_stat`); the knee's error
is the standard error of log10 f_k over seeds (not a bootstrap).  The
verdict per St' is :func:`granviz.analysis.knee.knee_verdict` on the knees
in U0/a against Lz.
"""

from __future__ import annotations

import math
import os
import time as _time
from dataclasses import dataclass

import numpy as np

from granviz.checks import json_safe
from granviz.paper.table2 import seed_stat
from granviz.runs.campaign import ensure_run, file_state
from granviz.runs.sampling import DT_SAMPLE, SamplingGrid
from granviz.studies.tasks import FileLock, atomic_write, run_tasks

__all__ = [
    "DEFAULT_LENGTHS",
    "DEFAULT_ST",
    "DENSITY",
    "SLAB_HEIGHT",
    "VC_GUESS",
    "PipeRun",
    "analyze_pipe_run",
    "count_bands",
    "estimate_file_bytes",
    "pipe_grid",
    "pipe_length_markdown",
    "pipe_length_specs",
    "position_every_for",
    "record_time",
    "report_finished",
    "run_pipe_length",
    "summarize_pipe_length",
    "write_outputs",
]

#: Spheres per a of pipe (Ichiki 1995: N = 30 in Lz = 80).
DENSITY = 0.375
#: Slab height of the density series, a (the paper's 20 slabs in 80 a).
SLAB_HEIGHT = 4.0
#: Kymograph bin, a.
KYMO_BIN = 1.0
DEFAULT_LENGTHS = (80.0, 160.0, 320.0, 640.0, 1280.0)
DEFAULT_ST = (10.0, 100.0)
#: V_c planned for the record length, U0 (Table II at Lz = 80, this code, 5 seeds:
#: 0.089 at St' = 10, 0.211 at St' = 100); other St' use the smaller one.
VC_GUESS = {10.0: 0.089, 100.0: 0.211}
#: Transient not analysed, a/U0.
T_SKIP = 1500.0
#: A kymograph bin is dense above this multiple of the row's mean (smoothed over 4 a).
BAND_FACTOR = 1.5
#: Log-spaced points of the spectra kept per run (figures).
N_SPECTRUM_POINTS = 60

CELL_QUANTITIES = ("V_bar", "V_c", "V_c_over_V_bar", "alpha", "f_c_over_f0", "f_s_over_f0",
                   "bands", "bands_per_80a", "log10_knee", "log10_knee_over_f0",
                   "log10_knee_scaled", "knee_a_lo", "knee_a_hi", "collisions_per_sample",
                   "capped_fraction")


@dataclass(frozen=True)
class PipeRun:
    """One run of the study.

    Attributes
    ----------
    st : float
    lz : float
        Pipe length, a.
    seed : int
    params : sim.SimParams
    t_end : float
        Run length, a/U0 (``t_skip`` + record).
    t_skip : float
        Transient left out of the analysis, a/U0.
    grid : SamplingGrid
    path : str
        Final run file.
    """

    st: float
    lz: float
    seed: int
    params: object
    t_end: float
    t_skip: float
    grid: object
    path: str

    @property
    def key(self):
        return f"st{_tag(self.st)}_lz{self.lz:g}_seed{self.seed}"


def _tag(st):
    return "inf" if math.isinf(st) else f"{st:g}"


def record_time(lz, st, f0_factor=4.0, vc_guess=None):
    """Spectral record needed for ``f0 <= f_c / f0_factor``, a/U0.

    ``T_rec = f0_factor Lz / V_c`` with V_c from ``vc_guess`` (default
    :data:`VC_GUESS`), rounded up to an even number of samples of 0.3 a/U0.
    """
    g = VC_GUESS if vc_guess is None else vc_guess
    vc = g.get(float(st), min(g.values()))
    n = int(math.ceil(float(f0_factor) * float(lz) / vc / DT_SAMPLE))
    n += n % 2
    return n * DT_SAMPLE


def position_every_for(lz):
    """Interval of stored particle frames, a/U0: 15 a/U0 per 80 a of pipe."""
    return 15.0 * max(1, int(round(float(lz) / 80.0)))


def pipe_grid(lz):
    """The sampling grid of a pipe of length ``lz`` (slabs of 4 a, bins of 1 a)."""
    lz = float(lz)
    n_slabs = int(round(lz / SLAB_HEIGHT))
    if abs(n_slabs * SLAB_HEIGHT - lz) > 1e-9 or n_slabs < 2:
        raise ValueError(f"Lz = {lz:g} must be a multiple of the slab height {SLAB_HEIGHT:g} a "
                         "and at least two slabs")
    return SamplingGrid(n_slabs=n_slabs, n_bins=int(round(lz / KYMO_BIN)),
                        position_every=position_every_for(lz))


def estimate_file_bytes(lz, t_end):
    """Approximate size of a run file, bytes (float64 rows; HDF5 overhead left out)."""
    lz = float(lz)
    n_samples = t_end / DT_SAMPLE
    n = int(round(DENSITY * lz))
    per_sample = 8 * (lz / SLAB_HEIGHT + lz / KYMO_BIN + 2) + 8 * 3 + 8
    per_frame = 2 * 8 * 3 * n + 16
    return int(n_samples * per_sample + t_end / position_every_for(lz) * per_frame)


def pipe_length_specs(out_dir, lengths=DEFAULT_LENGTHS, st_values=DEFAULT_ST, seeds=3,
                      overrides=None, f0_factor=4.0, t_record=None, t_skip=T_SKIP,
                      first_seed=0, vc_guess=None):
    """The runs of the study.

    Parameters
    ----------
    out_dir : str or os.PathLike
    lengths : sequence of float
        Pipe lengths Lz, a (multiples of 4, N = 0.375 Lz must be whole).
    st_values : sequence of float
        St' values (>= 0).
    seeds : int
        Seeds per point.
    overrides : dict, optional
        SimParams fields for every run (hydro, dt, r_lub, hydro_every, ...).
    f0_factor : float
        Record so that f0 <= f_c / f0_factor (:func:`record_time`).
    t_record : float, optional
        Fixed record length for every run, a/U0 (instead of f0_factor).
    t_skip : float
        Transient, a/U0.

    Returns
    -------
    list of PipeRun
    """
    from sim import SimParams

    lengths = [float(v) for v in lengths]
    st_values = [float(s) for s in st_values]
    if not lengths or not st_values:
        raise ValueError("lengths and st_values must hold at least one value each")
    if len(set(lengths)) != len(lengths) or len(set(st_values)) != len(st_values):
        raise ValueError("lengths and st_values must not repeat a value")
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ValueError(f"seeds must be a positive integer, got {seeds!r}")
    if not (math.isfinite(f0_factor) and f0_factor > 0):
        raise ValueError(f"f0_factor must be a positive number, got {f0_factor!r}")
    if not (math.isfinite(t_skip) and t_skip >= 0):
        raise ValueError(f"t_skip must be a time >= 0, got {t_skip!r}")
    if t_record is not None and not (math.isfinite(t_record) and t_record > 0):
        raise ValueError(f"t_record must be a positive time, got {t_record!r}")
    over = dict(overrides or {})
    out_dir = os.fspath(out_dir)
    specs = []
    for st in st_values:
        for lz in lengths:
            n = DENSITY * lz
            if abs(n - round(n)) > 1e-9:
                raise ValueError(f"Lz = {lz:g}: N = 0.375 Lz = {n:g} is not a whole number "
                                 "(use a multiple of 8 a)")
            grid = pipe_grid(lz)
            rec = record_time(lz, st, f0_factor, vc_guess) if t_record is None else \
                2 * math.ceil(float(t_record) / DT_SAMPLE / 2) * DT_SAMPLE
            t_end = round(float(t_skip) + rec, 6)
            for seed in range(int(first_seed), int(first_seed) + int(seeds)):
                params = SimParams(st=st, n=int(round(n)), box=(6.0, 2.0, lz), seed=seed, **over)
                path = os.path.join(out_dir, f"st{_tag(st)}_lz{lz:g}_seed{seed}.h5")
                specs.append(PipeRun(st, lz, seed, params, t_end, float(t_skip), grid, path))
    return specs


def count_bands(kymo, dz=KYMO_BIN, height=SLAB_HEIGHT, factor=BAND_FACTOR):
    """Dense bands per kymograph row (module docstring), averaged over rows.

    Parameters
    ----------
    kymo : array_like, shape (T, n_bins)
        Density along z (periodic) against time.
    dz : float
        Bin width, a.
    height : float
        Smoothing height and shortest band, a.
    factor : float
        A bin is dense above ``factor`` times its row's mean.

    Returns
    -------
    float
        Mean number of bands per row.
    """
    from granviz.analysis.density import smooth_kymograph

    k = np.asarray(kymo, dtype=float)
    if k.ndim != 2 or k.shape[0] < 1 or k.shape[1] < 2:
        raise ValueError(f"kymo must be (T, n_bins) with n_bins >= 2, got shape {k.shape}")
    width = max(1, int(round(height / dz)))
    sm = smooth_kymograph(k, dz, height) / width
    mean = sm.mean(axis=1, keepdims=True)
    dense = sm > factor * np.where(mean > 0, mean, np.inf)
    counts = np.zeros(k.shape[0])
    for i, row in enumerate(dense):
        if row.all():
            counts[i] = 1.0 if row.size * dz >= height else 0.0
            continue
        if not row.any():
            continue
        # rotate so the row starts on a dilute bin: runs do not wrap
        r = np.roll(row, -int(np.argmin(row)))
        d = np.diff(np.concatenate([[0], r.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        counts[i] = np.count_nonzero((ends - starts) * dz >= height)
    return float(counts.mean())


def _log_binned(f, S, n=N_SPECTRUM_POINTS):
    edges = np.logspace(math.log10(f[0]), math.log10(f[-1]) + 1e-12, n + 1)
    idx = np.digitize(f, edges) - 1
    fb, Sb = [], []
    for b in range(n):
        m = idx == b
        if np.any(m):
            fb.append(float(np.exp(np.mean(np.log(f[m])))))
            Sb.append(float(np.mean(S[m])))
    return fb, Sb


def analyze_pipe_run(path, t_skip=T_SKIP, max_kymo_rows=16384):
    """V-bar, V_c, bands, alpha and the knee of one run file (module docstring).

    Parameters
    ----------
    path : str
    t_skip : float
        Samples at t <= t_skip are left out, a/U0.
    max_kymo_rows : int
        The kymograph is read every ``ceil(T / max_kymo_rows)``-th row (V_c
        and bands; a cluster moves far less than Lz / 4 between such rows).

    Returns
    -------
    dict
        ``file`` (base name), ``lz``, ``n_record``, ``t_record`` (a/U0), ``f0`` (U0/a), ``V_bar``,
        ``V_c`` (U0), ``f_c_over_f0``, ``f_s_over_f0``, ``alpha``, ``knee``
        (the :class:`granviz.analysis.knee.KneeFit` keys without arrays, f_k in
        U0/a), ``log10_knee`` (U0/a), ``log10_knee_over_f0``, ``log10_knee_scaled``
        (log10 of f_k Lz / V_c), ``bands``, ``bands_per_80a``, ``kymo_stride``,
        ``spectrum_f`` (U0/a), ``spectrum_S`` (log-binned), ``transient``,
        ``collisions_per_sample`` (over the record), ``capped_fraction`` (samples
        of the whole run whose steps all reached the collision sweep's event cap,
        50 N + 1000 per step), ``note``.
    """
    import h5py

    from granviz.analysis.density import cluster_speed, smooth_kymograph
    from granviz.analysis.knee import fit_knee
    from granviz.analysis.spectra import fit_alpha, slab_spectrum
    from granviz.paper.table2 import transient_time
    from granviz.runs.runfile import open_run

    with open_run(path) as rf:
        params, sm, dt_s = rf.params, rf.sampling, rf.dt_sample
        times = rf.sample_times
        slab_all = rf.slab_density
        vb_all = rf.v_bar
        nc_all = rf.n_collisions
        sample_every = int(sm["sample_every"])
        n_samples = rf.n_samples
    lz = float(params.box[2])
    first = int(np.searchsorted(times, float(t_skip) + 1e-9))
    n = n_samples - first
    n -= n % 2
    if n < 64:
        raise ValueError(f"{path}: {n} samples after t_skip = {t_skip:g}; at least 64 are needed")
    first = n_samples - n
    slab = slab_all[first:]
    vb = vb_all[first:]
    stride = max(1, int(math.ceil(n / int(max_kymo_rows))))
    with h5py.File(path, "r") as h5:
        kymo = h5["observables/kymograph/value"][first:n_samples:stride]
    n_bins = int(sm["n_bins"])
    dz = lz / n_bins
    slab_h = lz / int(sm["n_slabs"])
    v_bar = float(np.mean(vb))
    v_c = float(cluster_speed(smooth_kymograph(kymo, dz, slab_h), dz, dt_s * stride))
    f0 = 1.0 / (n * dt_s)
    f_over_f0, S = slab_spectrum(slab, dt_s, n_last=n)
    f = f_over_f0 * f0
    f_c, f_s = v_c / lz, v_bar / slab_h
    notes = []
    alpha = math.nan
    if math.isfinite(f_c) and f_c > 0 and f_s > 2 * f_c:
        try:
            alpha = fit_alpha(f_over_f0, S, f_c / f0, f_s / f0).alpha
        except ValueError as exc:
            notes.append(f"alpha: {exc}")
    else:
        notes.append("alpha: no range f_c .. f_s")
    knee = {}
    try:
        kf = fit_knee(f, S, f_lo=f[0], f_hi=f_s if f_s > 8 * f[0] else f[-1])
        knee = {k: v for k, v in kf.items() if k not in ("log_f", "log_S")}
    except ValueError as exc:
        notes.append(f"knee: {exc}")
    lk = knee.get("log10_f_k", math.nan)
    try:
        tr = transient_time(slab_all, vb_all, dt_s)
    except ValueError:
        tr = math.nan
    bands = count_bands(kymo, dz=dz)
    sf, sS = _log_binned(f, S)
    # the collision sweep stops a step at 50 N + 1000 contact events (sim.simulation);
    # a sample whose steps all reached it is a jammed, chattering configuration
    cap = (50 * int(params.n) + 1000) * sample_every
    dnc = np.diff(nc_all)
    capped = float(np.mean(dnc >= cap)) if dnc.size else math.nan
    first_capped = np.flatnonzero(dnc >= cap)
    if first_capped.size:
        notes.append(f"event cap reached in {capped:.1%} of samples, first at "
                     f"t = {times[first_capped[0] + 1]:g}")
    return {"file": os.path.basename(os.fspath(path)), "lz": lz, "n": int(params.n), "st": float(params.st),
            "n_record": int(n), "t_record": n * dt_s, "f0": f0, "V_bar": v_bar, "V_c": v_c,
            "V_c_over_V_bar": v_c / v_bar if v_bar else math.nan,
            "f_c_over_f0": f_c / f0, "f_s_over_f0": f_s / f0, "alpha": alpha, "knee": knee,
            "log10_knee": lk, "log10_knee_over_f0": lk - math.log10(f0),
            "log10_knee_scaled": (lk + math.log10(lz / v_c)) if v_c > 0 else math.nan,
            "knee_a_lo": knee.get("a_lo", math.nan), "knee_a_hi": knee.get("a_hi", math.nan),
            "knee_at_edge": bool(knee.get("at_edge", False)),
            "bands": bands, "bands_per_80a": bands * 80.0 / lz, "kymo_stride": stride,
            "spectrum_f": sf, "spectrum_S": sS, "transient": tr, "t_skip": float(t_skip),
            "collisions_per_sample": float(dnc[first - 1:].mean()) if dnc.size else math.nan,
            "capped_fraction": capped,
            "note": "; ".join(notes)}


def _task(spec):
    """One (St', Lz, seed): run (or skip, or resume) and analyse; plain numbers out."""
    try:
        from distributed import get_worker
        worker = get_worker().address
    except (ImportError, ValueError):
        worker = None
    with FileLock(spec.path + ".lock", timeout=3600.0):
        res = ensure_run(spec.params, spec.t_end, spec.path, grid=spec.grid)
    if res["status"] == "interrupted":
        raise RuntimeError(f"{spec.path}: run interrupted at t = {res['t']:g}")
    out = {"key": spec.key, "st": spec.st, "lz": spec.lz, "seed": spec.seed,
           "file": os.path.basename(spec.path), "status": res["status"],
           "resumed_from": res["resumed_from"], "wall_time": res["wall_time"],
           "worker": worker, "worker_pid": res["worker_pid"], "t_end": res["t"],
           "file_bytes": os.path.getsize(spec.path)}
    out.update(analyze_pipe_run(spec.path, t_skip=spec.t_skip))
    return out


def summarize_pipe_length(runs, z=2.0):
    """Cells over seeds and the verdict per St' (module docstring).

    Parameters
    ----------
    runs : list of dict
        Per-run results (:func:`analyze_pipe_run` plus ``st``, ``lz``, ``seed``).
    z : float
        Standard errors that count as consistent in the verdict.

    Returns
    -------
    dict
        ``schema``, ``runs``, ``cells`` (per St' and Lz: ``n_seeds``, a
        :func:`granviz.paper.table2.seed_stat` per quantity, the seed-averaged
        log-binned ``spectrum_f``/``spectrum_S``), ``verdicts`` (per St':
        :func:`granviz.analysis.knee.knee_verdict`, plus ``lz``, ``log10_knee``,
        ``log10_knee_err``).  A cell whose knee lies on the lower limit of the fit
        range in more than half of its seeds has ``knee_resolved`` False and
        enters the verdict as no value (the knee is only bounded from above).
    """
    from granviz.analysis.knee import knee_verdict

    st_axis = sorted({float(r["st"]) for r in runs})
    lz_axis = sorted({float(r["lz"]) for r in runs})
    cells = []
    for st in st_axis:
        for lz in lz_axis:
            rs = sorted((r for r in runs if float(r["st"]) == st and float(r["lz"]) == lz),
                        key=lambda r: r["seed"])
            if not rs:
                continue
            walls = [r["wall_time"] for r in rs if r.get("status") in ("new", "resumed")
                     and r.get("wall_time") is not None]
            c = {"st": st, "lz": lz, "n": int(round(DENSITY * lz)), "n_seeds": len(rs),
                 "wall_time_s": float(np.median(walls)) if walls else None,
                 "file_bytes": max((r.get("file_bytes", 0) for r in rs), default=0),
                 "seeds": [r["seed"] for r in rs],
                 "knees_at_edge": int(sum(bool(r.get("knee_at_edge")) for r in rs)),
                 "t_record": float(rs[0].get("t_record", math.nan))}
            for q in CELL_QUANTITIES:
                c[q] = seed_stat([r.get(q, math.nan) for r in rs], "seeds")
            lens = {len(r.get("spectrum_f", [])) for r in rs}
            if len(lens) == 1 and lens != {0}:
                c["spectrum_f"] = list(np.mean([r["spectrum_f"] for r in rs], axis=0))
                c["spectrum_S"] = list(np.mean([r["spectrum_S"] for r in rs], axis=0))
            cells.append(c)
    verdicts = {}
    for st in st_axis:
        cs = [c for c in cells if c["st"] == st]
        for c in cs:
            # a knee on the lowest point the fit allows is a bound (the knee lies at or
            # below it), not a value; the record grows with Lz, so such bounds would
            # move as 1/Lz by construction and must not enter the verdict
            c["knee_resolved"] = c["knees_at_edge"] * 2 <= c["n_seeds"]
        lz = [c["lz"] for c in cs]
        y = [c["log10_knee"]["mean"] if c["knee_resolved"] else math.nan for c in cs]
        e = [c["log10_knee"]["err"] for c in cs]
        y = [math.nan if v is None else v for v in y]
        e = [math.nan if v is None else v for v in e]
        v = knee_verdict(lz, y, e, z=z)
        v.update(lz=lz, log10_knee=y, log10_knee_err=e)
        verdicts[_tag(st)] = v
    return {"schema": "granviz.pipe_length", "schema_version": 1, "st_values": st_axis,
            "lengths": lz_axis, "runs": list(runs), "cells": cells, "verdicts": verdicts}


def _fmt(stat, spec=".3g"):
    from granviz.paper.report import format_value
    return format_value(stat["mean"], stat["err"], spec)


def _meaning(verdicts):
    """What the verdicts mean for Table II (one paragraph)."""
    vs = {k: v["verdict"] for k, v in verdicts.items()}
    if vs and all(v == "periodicity" for v in vs.values()):
        return ("The knee follows the period: at Lz = 80 the low-frequency end of the 1/f^alpha "
                "range of Table II is set by the periodic cell (f_c = V_c / Lz), not by the "
                "dynamics; f_c/f0 and the lower end of the alpha fit are properties of the "
                "80-a cell, and alpha over f_c..f_s is measured on a range whose lower end "
                "would move down in a longer pipe.")
    if vs and all(v == "intrinsic" for v in vs.values()):
        return ("The knee settles at an Lz-independent frequency: the low-frequency end is an "
                "intrinsic cluster scale, so a pipe longer than the settled length would not "
                "change Table II's alpha range; at Lz = 80 it is still bounded by the cell "
                "where the cell is shorter than that length.")
    return ("The data do not decide between the two readings at the lengths run (see the "
            "verdict lines: error bars too wide or too few lengths); Table II's low-frequency "
            "end stays open: f_c/f0 and alpha's lower fit limit may belong to the 80-a cell.")


def pipe_length_markdown(summary):
    """The study as Markdown: settings, the cells, the verdict per St', its meaning."""
    s = summary.get("settings", {})
    lines = ["# Pipe length and the low-frequency knee", "",
             f"N = {DENSITY} Lz spheres in 6 x 2 x Lz; slabs of {SLAB_HEIGHT:g} a, kymograph "
             f"bins of {KYMO_BIN:g} a; hydro settings: {s.get('hydro_label', '?')}; "
             f"{s.get('seeds', '?')} seed(s); transient {s.get('t_skip', '?')} a/U0 left out; "
             f"record planned for f0 <= f_c / {s.get('f0_factor', '?')}. Mean ± standard error "
             "over seeds (the knee: of log10 f_k over seeds).", ""]
    if s.get("accuracy_note"):
        lines += [s["accuracy_note"], ""]
    cols = ["St'", "Lz", "N", "seeds", "record (a/U0)", "V-bar", "V_c", "f_c/f0", "f_s/f0",
            "alpha", "bands / 80 a", "knee f_k (U0/a)", "f_k/f0", "f_k Lz/V_c", "slopes lo/hi",
            "wall s / run", "file MB", "event-capped samples"]
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for c in summary["cells"]:
        lk = c["log10_knee"]
        fk = "n/a" if lk["mean"] is None or not math.isfinite(lk["mean"]) else (
            f"at the range edge in {c['knees_at_edge']} of {c['n_seeds']} seeds: <= "
            f"{10 ** lk['mean']:.3g}, not resolved") if not c.get("knee_resolved", True) else (
            f"{10 ** lk['mean']:.3g} (log10 {lk['mean']:.2f} ± "
            f"{lk['err'] if lk['err'] is not None and math.isfinite(lk['err']) else float('nan'):.2f})")
        lo, sc = c["log10_knee_over_f0"], c["log10_knee_scaled"]
        p = (lambda st: "n/a" if st["mean"] is None or not math.isfinite(st["mean"])
             else f"{10 ** st['mean']:.3g}")
        lines.append("| " + " | ".join([
            _tag(c["st"]), f"{c['lz']:g}", str(c["n"]), str(c["n_seeds"]),
            f"{c['t_record']:.0f}", _fmt(c["V_bar"]), _fmt(c["V_c"]),
            _fmt(c["f_c_over_f0"], ".2f"), _fmt(c["f_s_over_f0"], ".0f"),
            _fmt(c["alpha"], ".2f"), _fmt(c["bands_per_80a"], ".2f"), fk, p(lo), p(sc),
            f"{_fmt(c['knee_a_lo'], '.2f')} / {_fmt(c['knee_a_hi'], '.2f')}",
            "-" if c.get("wall_time_s") is None else f"{c['wall_time_s']:.0f}",
            f"{c.get('file_bytes', 0) / 1e6:.0f}", _fmt(c["capped_fraction"], ".2f")]) + " |")
    lines += ["", "## Verdict", ""]
    for st, v in summary["verdicts"].items():
        lines.append(f"- St' = {st}: **{v['verdict']}** ({v['reason']}).")
    lines += ["", "## What it means for Table II", "", _meaning(summary["verdicts"]), ""]
    if summary.get("failed"):
        lines += ["Failed runs: " + "; ".join(f"{k}: {v}" for k, v in summary["failed"].items()),
                  ""]
    if summary.get("missing"):
        lines += ["Not run: " + ", ".join(summary["missing"]), ""]
    return "\n".join(lines)


def spectra_figure(summary):
    """Seed-averaged slab spectra per St': against f / f0 and against f Lz / V_c."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sts = summary["st_values"]
    fig = Figure(figsize=(10, 3.6 * max(1, len(sts))), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_2d(fig.subplots(max(1, len(sts)), 2, squeeze=False))
    for i, st in enumerate(sts):
        for c in (c for c in summary["cells"] if c["st"] == st and "spectrum_f" in c):
            f = np.asarray(c["spectrum_f"])
            S = np.asarray(c["spectrum_S"])
            f0 = 1.0 / c["t_record"]
            vc = c["V_c"]["mean"]
            lab = f"Lz = {c['lz']:g}"
            axes[i, 0].loglog(f / f0, S, label=lab)
            if vc is not None and math.isfinite(vc) and vc > 0:
                axes[i, 1].loglog(f * c["lz"] / vc, S, label=lab)
            lk = c["log10_knee"]["mean"]
            if lk is not None and math.isfinite(lk):
                axes[i, 0].axvline(10 ** lk / f0, lw=0.6, ls=":",
                                   color=axes[i, 0].lines[-1].get_color())
        axes[i, 0].set_xlabel("f / f0")
        axes[i, 1].set_xlabel("f Lz / V_c")
        for ax in axes[i]:
            ax.set_ylabel("S(f)")
            ax.set_title(f"St' = {_tag(st)}")
            ax.legend(fontsize=7)
    return fig


def knee_figure(summary):
    """The knee f_k (U0/a) against Lz per St', with a 1/Lz guide line."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.5, 4), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for st, v in summary["verdicts"].items():
        lz = np.asarray(v["lz"], dtype=float)
        y = np.asarray(v["log10_knee"], dtype=float)
        e = np.nan_to_num(np.asarray(v["log10_knee_err"], dtype=float))
        ok = np.isfinite(y)
        if not np.any(ok):
            continue
        ax.errorbar(lz[ok], 10 ** y[ok], yerr=[10 ** y[ok] - 10 ** (y[ok] - e[ok]),
                                               10 ** (y[ok] + e[ok]) - 10 ** y[ok]],
                    marker="o", capsize=3, label=f"St' = {st} ({v['verdict']})")
        ax.plot(lz[ok], 10 ** y[ok][0] * lz[ok][0] / lz[ok], ls="--", lw=0.8, color="grey")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("Lz (a)")
    ax.set_ylabel("knee f_k (U0/a)")
    ax.set_title("knee against pipe length (dashed: 1/Lz)")
    ax.legend(fontsize=8)
    return fig


def kymograph_figure(path, t_window=None):
    """Kymograph (density over z and t) of one run file: the last ``t_window`` a/U0."""
    import h5py
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from granviz.analysis.density import smooth_kymograph
    from granviz.runs.runfile import open_run

    with open_run(path) as rf:
        params, n_samples, dt_s = rf.params, rf.n_samples, rf.dt_sample
    lz = float(params.box[2])
    t_window = 3.0 * lz / 0.1 if t_window is None else float(t_window)
    rows = min(n_samples, int(t_window / dt_s))
    stride = max(1, rows // 1500)
    with h5py.File(path, "r") as h5:
        k = h5["observables/kymograph/value"][n_samples - rows:n_samples:stride]
    k = smooth_kymograph(k, lz / k.shape[1], SLAB_HEIGHT)
    fig = Figure(figsize=(10, 4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    t0 = (n_samples - rows) * dt_s
    im = ax.imshow(k.T, origin="lower", aspect="auto", cmap="magma",
                   extent=[t0, t0 + rows * dt_s, 0, lz])
    ax.set_xlabel("t (a/U0)")
    ax.set_ylabel("z (a)")
    ax.set_title(f"kymograph, Lz = {lz:g}, N = {params.n}, St' = {params.st:g} "
                 f"(smoothed over {SLAB_HEIGHT:g} a)")
    fig.colorbar(im, ax=ax, shrink=0.85, label="sphere volume per 4 a")
    return fig


def _finish_summary(runs, specs, lengths, st_values, seeds, f0_factor, t_skip, t_record,
                    hydro_label, accuracy_note, z, wall0):
    summary = summarize_pipe_length(runs, z=z)
    p0 = specs[0].params
    done = {r["key"] for r in runs}
    summary["missing"] = [s.key for s in specs if s.key not in done]
    summary["settings"] = {
        "lengths": [float(v) for v in lengths], "st_values": [float(v) for v in st_values],
        "seeds": int(seeds), "f0_factor": float(f0_factor), "t_skip": float(t_skip),
        "t_record": t_record, "density": DENSITY, "slab_height": SLAB_HEIGHT,
        "kymo_bin": KYMO_BIN, "hydro": p0.hydro, "dt": p0.dt, "r_lub": p0.r_lub,
        "hydro_every": p0.hydro_every, "hydro_method": p0.hydro_method,
        "hydro_label": hydro_label or f"{p0.hydro} r_lub={p0.r_lub:g} every={p0.hydro_every} "
                                      f"dt={p0.dt:g}",
        "accuracy_note": accuracy_note,
        "position_every": {f"{s.lz:g}": s.grid.position_every for s in specs},
        "t_end": {s.key: s.t_end for s in specs},
        "wall_time_s": _time.perf_counter() - wall0, "z": float(z)}
    return summary


def write_outputs(out_dir, summary):
    """Write ``pipe_length.json``/``.md`` and the figures into ``out_dir``; their paths.

    The kymograph figure is drawn from the longest pipe's first seed, whose
    run file must be in ``out_dir``.
    """
    import json

    from granviz.render.figures import fig_to_png_bytes

    out_dir = os.fspath(out_dir)
    paths = {"json": os.path.join(out_dir, "pipe_length.json"),
             "md": os.path.join(out_dir, "pipe_length.md"),
             "spectra": os.path.join(out_dir, "pipe_length_spectra.png"),
             "knee": os.path.join(out_dir, "pipe_length_knee.png"),
             "kymograph": os.path.join(out_dir, "pipe_length_kymograph.png")}
    atomic_write(paths["json"], json.dumps(json_safe(summary), indent=1, allow_nan=False))
    atomic_write(paths["md"], pipe_length_markdown(summary))
    atomic_write(paths["spectra"], fig_to_png_bytes(spectra_figure(summary)), binary=True)
    atomic_write(paths["knee"], fig_to_png_bytes(knee_figure(summary)), binary=True)
    runs = summary["runs"]
    if runs:
        longest = max(runs, key=lambda r: (r["lz"], -r["seed"]))
        atomic_write(paths["kymograph"], fig_to_png_bytes(kymograph_figure(
            os.path.join(out_dir, longest["file"]))), binary=True)
    else:
        del paths["kymograph"]
    return paths


def report_finished(out_dir, lengths=DEFAULT_LENGTHS, st_values=DEFAULT_ST, seeds=3,
                    overrides=None, hydro_label=None, accuracy_note=None, f0_factor=4.0,
                    t_record=None, t_skip=T_SKIP, z=2.0):
    """Analyse the finished run files of the study in ``out_dir`` (no simulation).

    The runs of :func:`pipe_length_specs` whose complete file is present and
    reaches its end time are analysed in this process; the others are listed
    under ``missing`` in the summary.  Writes the outputs (:func:`write_outputs`).

    Returns
    -------
    dict
        The summary, with ``paths``.
    """
    wall0 = _time.perf_counter()
    specs = pipe_length_specs(out_dir, lengths, st_values, seeds, overrides, f0_factor,
                              t_record, t_skip)
    runs = []
    for s in specs:
        st = file_state(s.path) if os.path.exists(s.path) else None
        if st is None or st[0] != s.params or not st[1] or st[2] < s.t_end - 1e-9:
            continue
        r = {"key": s.key, "st": s.st, "lz": s.lz, "seed": s.seed, "status": "skipped",
             "file_bytes": os.path.getsize(s.path)}
        r.update(analyze_pipe_run(s.path, t_skip=s.t_skip))
        runs.append(r)
    summary = _finish_summary(runs, specs, lengths, st_values, seeds, f0_factor, t_skip,
                              t_record, hydro_label, accuracy_note, z, wall0)
    summary["failed"] = {}
    summary["paths"] = write_outputs(out_dir, summary)
    return summary


def run_pipe_length(out_dir, lengths=DEFAULT_LENGTHS, st_values=DEFAULT_ST, seeds=3,
                    overrides=None, hydro_label=None, accuracy_note=None, f0_factor=4.0,
                    t_record=None, t_skip=T_SKIP, scheduler=None, n_workers=2, retries=3,
                    progress=True, z=2.0, on_submit=None):
    """Run the study on Dask and write ``pipe_length.json``/``.md`` and the figures.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Run files and outputs (created if missing; visible to all workers).
    lengths, st_values, seeds, overrides, f0_factor, t_record, t_skip
        As in :func:`pipe_length_specs`.
    hydro_label, accuracy_note : str, optional
        Written into the outputs (what the hydro settings are and cost).
    scheduler : str, optional
        Address of a running scheduler; default a LocalCluster of ``n_workers``
        single-threaded processes.
    retries : int
        Extra attempts of a task after an exception or a lost worker.
    progress : bool
        tqdm bar over finished runs, on stderr.
    z : float
        Standard errors that count as consistent (:func:`granviz.analysis.knee.knee_verdict`).
    on_submit : callable, optional
        ``on_submit(client, futures)`` after submission (tests).

    Returns
    -------
    dict
        The summary with ``settings``, ``failed``, ``paths``.
    """
    if isinstance(retries, bool) or not isinstance(retries, (int, np.integer)) or retries < 0:
        raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
    specs = pipe_length_specs(out_dir, lengths, st_values, seeds, overrides, f0_factor,
                              t_record, t_skip)
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    wall0 = _time.perf_counter()
    # longest runs first, so the short ones fill the gaps at the end
    order = sorted(specs, key=lambda s: -s.t_end * s.lz)
    done = run_tasks({s.key: (_task, (s,)) for s in order}, scheduler=scheduler,
                     n_workers=n_workers, retries=retries, progress=progress,
                     on_submit=on_submit)
    results, failed, attempts = done["results"], done["failed"], done["attempts"]
    address, workers_seen = done["scheduler"], done["workers"]

    runs = [results[s.key] for s in specs if s.key in results]
    summary = _finish_summary(runs, specs, lengths, st_values, seeds, f0_factor, t_skip,
                              t_record, hydro_label, accuracy_note, z, wall0)
    summary["scheduler"] = address
    summary["workers_seen"] = workers_seen
    summary["failed"] = failed
    summary["attempts"] = attempts
    paths = write_outputs(out_dir, summary)
    summary["paths"] = paths
    return summary
