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
Storage.  The sampling grid keeps the paper's slab height of 4 a
(``n_slabs = Lz / 4``, so f_s = V-bar / 4a keeps its meaning) at every
sample of 0.3 a/U0, stored as integer counts (exact), and kymograph bins of
1 a.  A run file must stay within a budget (:data:`DEFAULT_BUDGET`, 1 GB):
:func:`granviz.runs.storage.plan_storage` keeps the kymograph at every
sample and the frames every 15 a/U0 (the reproduce runs') when both fit,
and otherwise coarsens their intervals, half of the remaining budget each.
Every run's intervals and projected size are in the outputs
(``settings.storage``) and in its run file's ``sampling`` attributes; a run
whose slab series alone exceeds the budget is refused.

Record length.  The spectral record must resolve the low-frequency end:
``f0 = 1 / T_rec <= f_c / f0_factor`` with ``f_c = V_c / Lz`` (the return
frequency of a cluster), i.e. ``T_rec >= f0_factor Lz / V_c``.  V_c is not
known before the run and falls as the clusters coarsen with Lz (fewer bands
per 80 a, slower patterns; :data:`VC_MEASURED`), so the record is planned
from a conservative V_c per Lz (:func:`planned_vc`): the slowest seed
measured at the longest measured length up to Lz, lowered for longer pipes
by the steepest power law in Lz measured between consecutive lengths at
that St'.  The measured V_c checks it afterwards (``f_c_over_f0`` per run).
A run lasts ``t_skip + T_rec``; its first ``t_skip`` a/U0 (the transient
from the random start) are not analysed.

Analysis of one run (:func:`analyze_pipe_run`), over the samples after
``t_skip``: V-bar (mean downward speed), V_c (kymograph smoothed over the
4 a slab height, :func:`granviz.analysis.density.cluster_speed`), the
slab-averaged spectrum (:func:`granviz.analysis.spectra.slab_spectrum`,
triangular window), alpha over [f_c, f_s]
(:func:`granviz.analysis.spectra.fit_alpha`), the knee of the spectrum over
[f0, f_s] (:func:`granviz.analysis.knee.fit_knee`), the frequency of the
spectrum's maximum below f_s (``f_peak``, needs no model) and the dense
bands.

Dense bands.  A kymograph row, smoothed over 4 a along z (periodic), is
dense where it exceeds ``band_factor`` (1.5) times the mean density; a
band is a maximal periodic run of dense bins at least 4 a long.  The
bands per row are averaged over rows; the study reports them per pipe
and per 80 a of pipe (comparable across Lz).

Plugs.  Once the clusters coarsen into plugs the slab spectrum is a comb
at V_c / Lz and its harmonics, and its strongest tooth is the rate at which
plugs pass a slab.  The kymograph's strongest spatial mode m*
(:func:`granviz.analysis.density.dominant_mode`; m evenly spaced plugs give
m) measures that directly: the pattern passes a slab at m* V_c / Lz, with
spacing Lz / m*.  The same test against the return time reads it: slope -1
(m* fixed as Lz grows, the period holds a fixed number of plugs) or slope 0
(Lz / m* fixed, an intrinsic distance between plugs).

Over seeds.  Every quantity of a (St', Lz) cell is the mean and standard
error over seeds (:func:`granviz.paper.table2.seed_stat`); the knee's error
is the standard error of log10 f_k over seeds (not a bootstrap).

Verdict.  A knee that the period sets sits at the return frequency
V_c / Lz of the pattern, and V_c itself changes with Lz where the clusters
coarsen (St' = 100: 0.21 U0 at Lz = 80, 0.10 at 640).  So the verdict per
St' is :func:`granviz.analysis.knee.knee_verdict` on the knees in U0/a
against the return time T_r = Lz / V_c (cell means): slope -1 is the
period, slope 0 over the longest lengths an intrinsic scale.  Where V_c
does not change with Lz this is the test against Lz itself, which is kept
beside it (``verdicts[st]["against_lz"]``).  The markdown lists every
seed's f_k Lz / V_c: a knee fitted at a harmonic of the return frequency
(2 for two evenly spaced plugs) shows there.
"""

from __future__ import annotations

import itertools
import math
import os
import time as _time
from dataclasses import dataclass

import numpy as np

from granviz.checks import json_safe
from granviz.paper.table2 import seed_stat
from granviz.runs.campaign import POSITION_EVERY, ensure_run, file_state
from granviz.runs.sampling import DT_SAMPLE, SamplingGrid
from granviz.runs.storage import DEFAULT_BUDGET, plan_storage
from granviz.studies.tasks import FileLock, atomic_write, run_tasks

__all__ = [
    "COST_MS_PER_SAMPLE",
    "DEFAULT_BUDGET",
    "DEFAULT_LENGTHS",
    "DEFAULT_ST",
    "DENSITY",
    "SLAB_HEIGHT",
    "VC_MEASURED",
    "PipeRun",
    "analyze_pipe_run",
    "cost_per_sample",
    "count_bands",
    "fft_size",
    "pipe_grid",
    "pipe_length_markdown",
    "pipe_length_plan",
    "pipe_length_specs",
    "plan_markdown",
    "planned_vc",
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
#: V_c measured by this study, U0: {St': {Lz: (mean over seeds, slowest seed)}}
#: (assets/pipe_length.json, the run on the current resting solver and pipe
#: path; `auto` fidelity at 5 %: sd r_lub 5, v_t every 4 steps, dt 0.3; 3
#: seeds).  At St' = 100 V_c falls with Lz as the bands coarsen; at St' = 10
#: the plugs keep it at 0.097-0.103 from Lz = 80 to 320.
VC_MEASURED = {10.0: {80.0: (0.0972, 0.0857), 160.0: (0.1023, 0.1004),
                      320.0: (0.1033, 0.1028)},
               100.0: {80.0: (0.2105, 0.1985), 160.0: (0.1412, 0.1326),
                       320.0: (0.1013, 0.1008)}}
#: Cost of the study's runs, ms of one process per sample of 0.3 a/U0, at the
#: `auto` 5 % settings (sd, r_lub 5, v_t every 4 steps, dt 0.3), seed 0:
#: {St': {Lz: (fastest, slowest)}} over windows of `Simulation.step` (CPU time,
#: one process beside another).  Both St' end in a plug of resting spheres in
#: long pipes, and the plug sets the cost: St' = 100 at Lz = 320 is 0.45-0.51
#: ms to t = 3750, then 1.5, 3.5, 3.7 ms as it forms (t = 4500-6750); at 640
#: 0.33-1.2 ms to t = 4050, then 3.5 and 19 ms (t = 4500, 4950); at 1280 0.74
#: ms early and 28 ms over the first 24 500 samples of a study run (both
#: seeds).  St' = 10: at Lz = 80, 160 from t = 3000; at 320 four windows to
#: t = 3660 (0.46, 0.83, 1.44, 0.97 ms); at 1280 t = 60-780 and a saved plug of
#: 800 resting pairs (t = 3779, 100 steps).  At Lz = 640 the entries are whole
#: study runs instead (wall seconds over samples, two workers side by side, the
#: cheaper and the costlier of seeds 1 and 2; seed 0 was resumed): St' = 10
#: 392 and 436 s for 91 401 samples, St' = 100 477 and 1081 s for 133 001; the
#: windows measured there before (St' = 100: 19 ms at t = 4950, with 890
#: overlap repairs) were on an older resting solver.  Lengths between are
#: interpolated in log-log; a slowest window measured while the plug still
#: grows is a lower bound.
COST_MS_PER_SAMPLE = {
    10.0: {80.0: (0.025, 0.033), 160.0: (0.26, 0.35), 320.0: (0.46, 1.44),
           640.0: (4.29, 4.77), 1280.0: (1.12, 52.0)},
    100.0: {80.0: (0.023, 0.027), 160.0: (0.097, 0.106), 320.0: (0.45, 3.7),
            640.0: (3.59, 8.12), 1280.0: (0.74, 28.0)}}
#: Transient not analysed, a/U0.
T_SKIP = 1500.0
#: A kymograph bin is dense above this multiple of the row's mean (smoothed over 4 a).
BAND_FACTOR = 1.5
#: Log-spaced points of the spectra kept per run (figures).
N_SPECTRUM_POINTS = 60

CELL_QUANTITIES = ("V_bar", "V_c", "V_c_over_V_bar", "alpha", "f_c_over_f0", "f_s_over_f0",
                   "bands", "bands_per_80a", "log10_knee", "log10_knee_over_f0",
                   "log10_knee_scaled", "log10_peak", "peak_scaled", "plug_mode",
                   "plug_spacing", "log10_comb", "knee_a_lo", "knee_a_hi",
                   "collisions_per_sample",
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
        The storage plan's grid (intervals chosen for the budget).
    path : str
        Final run file.
    storage : granviz.runs.storage.StoragePlan, optional
        Intervals and projected size of the run file.
    vc_planned : float
        The V_c the record was planned for, U0 (NaN with a fixed record).
    """

    st: float
    lz: float
    seed: int
    params: object
    t_end: float
    t_skip: float
    grid: object
    path: str
    storage: object = None
    vc_planned: float = math.nan

    @property
    def key(self):
        return f"st{_tag(self.st)}_lz{self.lz:g}_seed{self.seed}"


def _tag(st):
    return "inf" if math.isinf(st) else f"{st:g}"


def planned_vc(lz, st):
    """Conservative V_c for planning the record of a pipe of length ``lz``, U0.

    The slowest seed of :data:`VC_MEASURED` at the longest measured length
    ``L_m <= lz`` (the shortest measured one for a shorter pipe), times
    ``(lz / L_m) ** -b`` with ``b`` the steepest decline of log V_c (seed
    mean) against log Lz between consecutive measured lengths at this St'
    (St' = 100: 0.58 from 80 to 160, 0.48 from 160 to 320), and ``b = 0``
    where V_c does not decline (St' = 10: it rises by 0.07 and 0.02; a rise
    is not extrapolated).  A St' not measured takes the smaller of the
    measured St' values' plans.

    Conservative by construction (the slowest seed, the steepest decline);
    the one longer run measured before (St' = 100, Lz = 640, 2 seeds that
    did not finish, to t = 8834 and 10500 a/U0) gave 0.100 and 0.103
    against 0.068 planned.

    Returns
    -------
    v_c : float
        U0.
    how : str
        The rule as applied, in words.
    """
    lz, st = float(lz), float(st)
    if st not in VC_MEASURED:
        plans = [planned_vc(lz, s) + (s,) for s in VC_MEASURED]
        v, how, s_min = min(plans)
        return v, f"St' = {_tag(st)} not measured: the smaller plan, St' = {_tag(s_min)}'s ({how})"
    table = VC_MEASURED[st]
    lengths = sorted(table)
    slopes = [math.log(table[a][0] / table[b][0]) / math.log(b / a)
              for a, b in itertools.pairwise(lengths)]
    b = max(0.0, max(slopes) if slopes else max(
        math.log(t[a][0] / t[c][0]) / math.log(c / a)
        for t in VC_MEASURED.values() for a, c in itertools.pairwise(sorted(t))))
    below = [L for L in lengths if L <= lz + 1e-9]
    lm = below[-1] if below else lengths[0]
    v_slow = table[lm][1]
    if lz <= lm:
        return v_slow, f"slowest seed at Lz = {lm:g}"
    v = v_slow * (lz / lm) ** (-b)
    return v, f"slowest seed at Lz = {lm:g} ({v_slow:g}) x (Lz / {lm:g})^-{b:.2f}"


def fft_size(n):
    """The smallest even number >= ``n`` with no prime factor above 5.

    numpy's FFT of a length with a large prime factor (900 926 = 2 x 13 x
    34651) takes several times as long as of a 5-smooth one (README, "Pipe
    length"); the planned records have such lengths.
    """
    m = max(2, int(n))
    while True:
        k = m
        for p in (2, 3, 5):
            while k % p == 0:
                k //= p
        if k == 1 and m % 2 == 0:
            return m
        m += 1


def record_time(lz, st, f0_factor=4.0, vc_guess=None):
    """Spectral record needed for ``f0 <= f_c / f0_factor``, a/U0.

    ``T_rec = f0_factor Lz / V_c`` with V_c from :func:`planned_vc` (or, given
    ``vc_guess``, a dict St' -> V_c for every Lz; other St' take its smallest),
    rounded up to a number of samples of 0.3 a/U0 that :func:`fft_size` gives.
    """
    if vc_guess is None:
        vc = planned_vc(lz, st)[0]
    else:
        vc = vc_guess.get(float(st), min(vc_guess.values()))
    n = int(math.ceil(float(f0_factor) * float(lz) / vc / DT_SAMPLE - 1e-9))
    return fft_size(n) * DT_SAMPLE


def pipe_grid(lz):
    """The finest sampling grid of a pipe of length ``lz``: slabs of 4 a (counts,
    stored compact), bins of 1 a, a kymograph row every sample, frames every
    15 a/U0; :func:`granviz.runs.storage.plan_storage` coarsens the last two
    for the file budget."""
    lz = float(lz)
    n_slabs = int(round(lz / SLAB_HEIGHT))
    if abs(n_slabs * SLAB_HEIGHT - lz) > 1e-9 or n_slabs < 2:
        raise ValueError(f"Lz = {lz:g} must be a multiple of the slab height {SLAB_HEIGHT:g} a "
                         "and at least two slabs")
    return SamplingGrid(n_slabs=n_slabs, n_bins=int(round(lz / KYMO_BIN)),
                        position_every=POSITION_EVERY, compact_slabs=True)


def cost_per_sample(lz, st=100.0):
    """(fastest, slowest) ms per sample of one run at the `auto` 5 % settings.

    :data:`COST_MS_PER_SAMPLE` of the measured St' nearest ``st`` (in log St';
    0 takes the smallest, inf the largest), interpolated in log Lz - log cost
    (and extrapolated with the nearest segment's slope).
    """
    lz = float(lz)
    keys = sorted(COST_MS_PER_SAMPLE)
    st = float(st)
    if st <= 0.0:
        key = keys[0]
    elif math.isinf(st):
        key = keys[-1]
    else:
        key = min(keys, key=lambda k: abs(math.log(k / st)))
    table = COST_MS_PER_SAMPLE[key]
    xs = sorted(table)
    out = []
    for col in (0, 1):
        lx = np.log(xs)
        ly = np.log([table[x][col] for x in xs])
        x = math.log(lz)
        i = int(np.clip(np.searchsorted(lx, x) - 1, 0, len(xs) - 2))
        slope = (ly[i + 1] - ly[i]) / (lx[i + 1] - lx[i])
        out.append(float(math.exp(ly[i] + slope * (x - lx[i]))))
    return tuple(out)


def pipe_length_specs(out_dir, lengths=DEFAULT_LENGTHS, st_values=DEFAULT_ST, seeds=3,
                      overrides=None, f0_factor=4.0, t_record=None, t_skip=T_SKIP,
                      first_seed=0, vc_guess=None, budget_bytes=DEFAULT_BUDGET):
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
    vc_guess : dict, optional
        St' -> V_c (U0) to plan every record from instead of
        :func:`planned_vc`.
    budget_bytes : float
        Size a run file should stay within (:func:`granviz.runs.storage.plan_storage`).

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
    if not (math.isfinite(budget_bytes) and budget_bytes > 0):
        raise ValueError(f"budget_bytes must be a positive number, got {budget_bytes!r}")
    over = dict(overrides or {})
    out_dir = os.fspath(out_dir)
    specs = []
    for st in st_values:
        for lz in lengths:
            n = DENSITY * lz
            if abs(n - round(n)) > 1e-9:
                raise ValueError(f"Lz = {lz:g}: N = 0.375 Lz = {n:g} is not a whole number "
                                 "(use a multiple of 8 a)")
            if t_record is None:
                rec = record_time(lz, st, f0_factor, vc_guess)
                vc = planned_vc(lz, st)[0] if vc_guess is None else \
                    vc_guess.get(st, min(vc_guess.values()))
            else:
                rec = 2 * math.ceil(float(t_record) / DT_SAMPLE / 2) * DT_SAMPLE
                vc = math.nan
            t_end = round(float(t_skip) + rec, 6)
            storage = plan_storage(lz, int(round(n)), t_end, DT_SAMPLE, budget_bytes,
                                   grid=pipe_grid(lz))
            for seed in range(int(first_seed), int(first_seed) + int(seeds)):
                params = SimParams(st=st, n=int(round(n)), box=(6.0, 2.0, lz), seed=seed, **over)
                path = os.path.join(out_dir, f"st{_tag(st)}_lz{lz:g}_seed{seed}.h5")
                specs.append(PipeRun(st, lz, seed, params, t_end, float(t_skip), storage.grid,
                                     path, storage, vc))
    return specs


def run_cost_s(spec):
    """Projected core seconds of one run, (fastest, slowest): :func:`cost_per_sample`
    of its St' and Lz times its samples."""
    n = int(round(spec.t_end / DT_SAMPLE))
    return tuple(c * 1e-3 * n for c in cost_per_sample(spec.lz, spec.st))


def _lpt_wall(costs, n_workers):
    """Wall time of ``costs`` (s) on ``n_workers``: longest first onto the least loaded."""
    load = [0.0] * max(1, int(n_workers))
    for c in sorted(costs, reverse=True):
        load[int(np.argmin(load))] += c
    return max(load)


def fit_time_budget(specs, hours, n_workers=2):
    """Leave out the costliest (St', Lz) until the study fits ``hours`` of wall time.

    The projected wall time (:func:`run_cost_s`, slowest column, scheduled
    longest first on ``n_workers``) of the runs kept is at most ``hours``;
    (St', Lz) cells are dropped whole, the costliest per run first.

    Parameters
    ----------
    specs : list of PipeRun
    hours : float or None
        Wall-time budget, hours; None keeps every run.
    n_workers : int

    Returns
    -------
    kept : list of PipeRun
    dropped : dict
        Cell key (``st10_lz640``) -> {"st", "lz", "s_per_run" (projected, slowest),
        "ms_per_sample" (fastest, slowest)}.
    """
    if hours is None:
        return list(specs), {}
    if not (isinstance(hours, (int, float)) and math.isfinite(hours) and hours > 0):
        raise ValueError(f"hours must be a positive number of hours, got {hours!r}")
    cells = {}
    for s in specs:
        cells.setdefault(_cell_key(s), []).append(s)
    keep = dict(cells)
    dropped = {}
    by_cost = sorted(cells, key=lambda k: -run_cost_s(cells[k][0])[1])
    for key in by_cost:
        wall = _lpt_wall([run_cost_s(s)[1] for v in keep.values() for s in v], n_workers)
        if wall <= hours * 3600.0:
            break
        s0 = keep.pop(key)[0]
        dropped[key] = {"st": s0.st, "lz": s0.lz, "s_per_run": run_cost_s(s0)[1],
                        "ms_per_sample": list(cost_per_sample(s0.lz, s0.st))}
    return [s for s in specs if _cell_key(s) in keep], dropped


def upgrade_records(specs, target_specs, hours, n_workers=2):
    """Give cells the longer record of ``target_specs`` where the time budget allows.

    The issue's "f0 <= f_c / 8 where it fits": starting from ``specs`` (the
    cells :func:`fit_time_budget` kept, at the minimum record), each (St', Lz)
    cell whose longer record fits the file budget takes it, cheapest extra
    projected time first (slowest column of :func:`run_cost_s`), as long as
    the projected wall time on ``n_workers`` stays within ``hours`` (every
    such cell when ``hours`` is None).

    Parameters
    ----------
    specs : list of PipeRun
    target_specs : list of PipeRun or None
        The same runs planned for the longer record (None: no upgrade).
    hours : float or None
    n_workers : int

    Returns
    -------
    specs : list of PipeRun
        ``specs`` with the upgraded cells' runs replaced, in the same order.
    upgraded : list of str
        Cell keys that took the longer record.
    """
    if not target_specs:
        return list(specs), []
    target = {s.key: s for s in target_specs}
    cells = {}
    for s in specs:
        cells.setdefault(_cell_key(s), []).append(s)
    chosen = dict(cells)

    def extra(key):
        return sum(run_cost_s(target[s.key])[1] - run_cost_s(s)[1] for s in cells[key])

    upgraded = []
    for key in sorted(cells, key=extra):
        longer = [target.get(s.key) for s in cells[key]]
        if any(t is None or not t.storage.fits for t in longer):
            continue
        trial = dict(chosen, **{key: longer})
        wall = _lpt_wall([run_cost_s(s)[1] for v in trial.values() for s in v], n_workers)
        if hours is None or wall <= hours * 3600.0:
            chosen = trial
            upgraded.append(key)
    by_key = {s.key: s for v in chosen.values() for s in v}
    return [by_key[s.key] for s in specs], sorted(upgraded)


def _longer_records(out_dir, lengths, st_values, seeds, overrides, f0_factor, f0_target,
                    t_record, t_skip, budget_bytes, vc_guess=None):
    """The runs planned for ``f0_target`` (None when there is nothing to upgrade)."""
    if f0_target is None or t_record is not None:
        return None
    if not (math.isfinite(f0_target) and f0_target >= f0_factor):
        raise ValueError(f"f0_target must be a number >= f0_factor ({f0_factor:g}), "
                         f"got {f0_target!r}")
    if f0_target == f0_factor:
        return None
    return pipe_length_specs(out_dir, lengths, st_values, seeds, overrides, f0_target, None,
                             t_skip, vc_guess=vc_guess, budget_bytes=budget_bytes)


def _time_note(dropped, hours, n_workers):
    if not dropped:
        return ""
    items = [f"St' = {_tag(d['st'])}, Lz = {d['lz']:g} ({_hours(d['s_per_run'])} per run at "
             f"{d['ms_per_sample'][1]:.3g} ms per sample)" for d in dropped.values()]
    return (f"Not run, over the time budget of {hours:g} h on {n_workers} workers (projected "
            "from the measured cost per sample, `COST_MS_PER_SAMPLE`, slowest window): "
            + "; ".join(items) + ".")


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
        The stored kymograph rows of the record (one every
        ``kymograph_every`` samples) are read every ``ceil(T_k /
        max_kymo_rows)``-th row (V_c and bands; a cluster moves far less than
        Lz / 4 between such rows).

    Returns
    -------
    dict
        ``file`` (base name), ``lz``, ``n_record``, ``t_record`` (a/U0), ``f0`` (U0/a), ``V_bar``,
        ``V_c`` (U0), ``f_c_over_f0``, ``f_s_over_f0``, ``alpha``, ``knee``
        (the :class:`granviz.analysis.knee.KneeFit` keys without arrays, f_k in
        U0/a), ``log10_knee`` (U0/a), ``log10_knee_over_f0``, ``log10_knee_scaled``
        (log10 of f_k Lz / V_c), ``log10_peak`` (U0/a) and ``peak_scaled``
        (f_peak Lz / V_c) of the spectrum's maximum below f_s, ``bands``,
        ``bands_per_80a``, ``plug_mode`` (m*, the kymograph's strongest
        spatial mode, :func:`granviz.analysis.density.dominant_mode`),
        ``plug_spacing`` (Lz / m*, a), ``plug_mode_share``, ``log10_comb``
        (log10 of m* V_c / Lz, U0/a: the frequency at which that pattern passes
        a slab), ``kymo_stride`` (samples between the kymograph rows used),
        ``kymograph_every`` (samples
        between stored rows), ``position_every`` (samples between frames),
        ``projected_bytes`` (the file's layout, 0 if not recorded),
        ``spectrum_f`` (U0/a), ``spectrum_S`` (log-binned), ``transient``,
        ``collisions_per_sample`` (over the record), ``capped_fraction`` (samples
        of the whole run whose steps all reached the collision sweep's event cap,
        50 N + 1000 per step), ``note``.
    """
    from granviz.analysis.density import cluster_speed, dominant_mode, smooth_kymograph
    from granviz.analysis.knee import fit_knee
    from granviz.analysis.spectra import fit_alpha, slab_spectrum
    from granviz.paper.table2 import transient_time
    from granviz.runs.runfile import open_run

    with open_run(path) as rf:
        params, sm, dt_s = rf.params, rf.sampling, rf.dt_sample
        times = rf.sample_times
        # stored counts as they are (uint16: a quarter of float64 at Lz = 1280)
        slab_all = rf.read_slab_density(raw=True)
        vb_all = rf.v_bar
        nc_all = rf.n_collisions
        sample_every = int(sm["sample_every"])
        n_samples = rf.n_samples
        k_every = rf.kymograph_every
        first = int(np.searchsorted(times, float(t_skip) + 1e-9))
        n = n_samples - first
        n -= n % 2
        if n < 64:
            raise ValueError(f"{path}: {n} samples after t_skip = {t_skip:g}; at least 64 are "
                             "needed")
        first = n_samples - n
        rows = rf.kymograph_slice(first, n_samples)
        stride = max(1, int(math.ceil((rows.stop - rows.start) / int(max_kymo_rows))))
        kymo = rf.h5["observables/kymograph/value"][rows.start:rows.stop:stride]
    lz = float(params.box[2])
    slab = slab_all[first:]
    vb = vb_all[first:]
    n_bins = int(sm["n_bins"])
    dz = lz / n_bins
    slab_h = lz / int(sm["n_slabs"])
    v_bar = float(np.mean(vb))
    kymo_dt = dt_s * k_every * stride
    v_c = (float(cluster_speed(smooth_kymograph(kymo, dz, slab_h), dz, kymo_dt))
           if len(kymo) >= 2 else math.nan)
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
    # the spectrum's maximum below f_s: a model-free low-frequency end (plugs make
    # the spectrum a comb at V_c / Lz and its harmonics, where a broken power law
    # may break at any tooth)
    below = f <= (f_s if math.isfinite(f_s) and f_s > f[0] else f[-1])
    f_peak = float(f[below][int(np.argmax(S[below]))]) if np.any(below) else math.nan
    try:
        tr = transient_time(slab_all, vb_all, dt_s)
    except ValueError:
        tr = math.nan
    bands = count_bands(kymo, dz=dz)
    try:
        mode, spacing, mode_share = dominant_mode(kymo, dz, slab_h)
    except ValueError as exc:
        mode, spacing, mode_share = math.nan, math.nan, math.nan
        notes.append(f"plug mode: {exc}")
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
            "log10_peak": math.log10(f_peak) if f_peak > 0 else math.nan,
            "peak_scaled": f_peak * lz / v_c if v_c > 0 else math.nan,
            "knee_a_lo": knee.get("a_lo", math.nan), "knee_a_hi": knee.get("a_hi", math.nan),
            "knee_at_edge": bool(knee.get("at_edge", False)),
            "bands": bands, "bands_per_80a": bands * 80.0 / lz,
            "plug_mode": mode, "plug_spacing": spacing, "plug_mode_share": mode_share,
            "log10_comb": (math.log10(mode * v_c / lz) if v_c > 0 and mode > 0
                           else math.nan),
            "kymo_stride": int(k_every * stride), "kymograph_every": int(k_every),
            "position_every": int(sm["position_every"]),
            "projected_bytes": int(sm.get("projected_bytes", 0)),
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
        y = _nan([c["log10_knee"]["mean"] if c["knee_resolved"] else None for c in cs])
        e = _nan([c["log10_knee"]["err"] for c in cs])
        # the return time Lz / V_c; a cell without a V_c gives no point
        t_ret = [L / u if _finite(u) and u > 0 else math.nan
                 for L, u in zip(lz, (c["V_c"]["mean"] for c in cs))]
        ok = [math.isfinite(t) for t in t_ret]

        def on_return(vals, errs):
            keep = [(t, a, b) for t, a, b, k in zip(t_ret, vals, errs, ok) if k]
            return knee_verdict([q[0] for q in keep], [q[1] for q in keep],
                                [q[2] for q in keep], z=z, x_name="Lz / V_c (a/U0)")

        v = on_return(y, e)
        v.update(lz=lz, log10_knee=y, log10_knee_err=e, return_time=t_ret,
                 against_lz=knee_verdict(lz, y, e, z=z),
                 peak=on_return(_nan([c["log10_peak"]["mean"] for c in cs]),
                                _nan([c["log10_peak"]["err"] for c in cs])),
                 comb=on_return(_nan([c["log10_comb"]["mean"] for c in cs]),
                                _nan([c["log10_comb"]["err"] for c in cs])),
                 mode_by_seed={f"{c['lz']:g}": [
                     int(r["plug_mode"]) for r in runs
                     if float(r["st"]) == st and float(r["lz"]) == c["lz"]
                     and _finite(r.get("plug_mode"))] for c in cs},
                 peak_scaled_by_seed={f"{c['lz']:g}": [
                     r["peak_scaled"] for r in runs
                     if float(r["st"]) == st and float(r["lz"]) == c["lz"]
                     and _finite(r.get("peak_scaled"))] for c in cs},
                 knee_scaled_by_seed={f"{c['lz']:g}": [
                     10 ** r["log10_knee"] * r["lz"] / r["V_c"] for r in runs
                     if float(r["st"]) == st and float(r["lz"]) == c["lz"]
                     and not r.get("knee_at_edge") and _finite(r.get("log10_knee"))
                     and _finite(r.get("V_c")) and r["V_c"] > 0] for c in cs})
        verdicts[_tag(st)] = v
    return {"schema": "granviz.pipe_length", "schema_version": 1, "st_values": st_axis,
            "lengths": lz_axis, "runs": list(runs), "cells": cells, "verdicts": verdicts}


def _finite(x):
    return x is not None and math.isfinite(x)


def _nan(xs):
    """None (a JSON null) as NaN."""
    return [math.nan if x is None else x for x in xs]


def _fmt(stat, spec=".3g"):
    from granviz.paper.report import format_value
    return format_value(stat["mean"], stat["err"], spec)


def _meaning(verdicts):
    """What the verdicts mean for Table II (one paragraph): the knees', then the
    spectral maximum's where that says otherwise, then the plugs' spacing."""
    text = _meaning_of({k: v["verdict"] for k, v in verdicts.items()})
    peaks = {k: v["peak"]["verdict"] for k, v in verdicts.items() if v.get("peak")}
    if peaks and len(peaks) == len(verdicts) and set(peaks.values()) == {"periodicity"} and any(
            v["verdict"] != "periodicity" for v in verdicts.values()):
        text += (" The spectrum's maximum below f_s, which needs no model, follows the "
                 "return frequency V_c / Lz at every St' (periodicity): "
                 + _meaning_of(peaks))
    for k, v in verdicts.items():
        comb = (v.get("comb") or {}).get("verdict")
        if comb == "intrinsic":
            text += (f" At St' = {k} the plugs' passing rate m* V_c / Lz settles, on "
                     "average over seeds, as the pipe grows (m* grows with Lz): in the longer "
                     "pipes the low-frequency end is the plugs' arrangement, not the period; "
                     "m* by seed above shows how far single pipes differ.")
        elif comb == "periodicity":
            text += (f" At St' = {k} the pipe holds the same number of plugs at every "
                     "length (m* V_c / Lz follows the return frequency).")
    return text


def _meaning_of(vs):
    """The paragraph for one set of verdicts {St': verdict}."""
    from granviz.analysis.knee import VERDICTS

    if vs and all(v == "periodicity" for v in vs.values()):
        return ("The low-frequency end follows the period: at Lz = 80 the end of the 1/f^alpha "
                "range of Table II is set by the periodic cell (f_c = V_c / Lz), not by the "
                "dynamics; f_c/f0 and the lower end of the alpha fit are properties of the "
                "80-a cell, and alpha over f_c..f_s is measured on a range whose lower end "
                "would move down in a longer pipe.")
    if vs and all(v == "intrinsic" for v in vs.values()):
        return ("The low-frequency end settles at an Lz-independent frequency: it is an "
                "intrinsic cluster scale, so a pipe longer than the settled length would not "
                "change Table II's alpha range; at Lz = 80 it is still bounded by the cell "
                "where the cell is shorter than that length.")
    if "periodicity" in vs.values() and "intrinsic" in vs.values():
        by = {w: ", ".join(f"St' = {k}" for k, x in vs.items() if x == w) for w in VERDICTS}
        return (f"The verdicts differ: the period at {by['periodicity']}, an intrinsic scale at "
                f"{by['intrinsic']}"
                + (f", undecided at {by['undecided']}" if by["undecided"] else "")
                + ". Where the period sets the knee, Table II's f_c = V_c / Lz and the lower "
                "end of its alpha range belong to the 80-a cell. Before reading a settled knee "
                "as a cluster scale, look at each seed's f_k Lz / V_c above: knees fitted on "
                "harmonics of the return frequency (2, 3, ...) in some seeds and on it in others "
                "settle on average without settling in any one pipe.")
    return ("The data do not decide between the two readings at the lengths run (see the "
            "verdict lines: error bars too wide or too few lengths); Table II's low-frequency "
            "end stays open: f_c/f0 and alpha's lower fit limit may belong to the 80-a cell.")


def pipe_length_markdown(summary):
    """The study as Markdown: settings, the cells, the verdict per St', its meaning."""
    s = summary.get("settings", {})
    lines = ["# Pipe length and the low-frequency knee", "",
             (f"N = {DENSITY} Lz spheres in 6 x 2 x Lz; slabs of {SLAB_HEIGHT:g} a, kymograph "
             f"bins of {KYMO_BIN:g} a; hydro settings: {s.get('hydro_label', '?')}; "
             f"{s.get('seeds', '?')} seed(s); transient {s.get('t_skip', '?')} a/U0 left out; "
             f"record planned for f0 <= f_c / {s.get('f0_factor', '?')} at least (longer where "
             "the time budget allows: f_c/f0 planned per cell below). Mean ± standard error "
             "over seeds (the knee: of log10 f_k over seeds)."), ""]
    if s.get("accuracy_note"):
        lines += [s["accuracy_note"], ""]
    cols = ["St'", "Lz", "N", "seeds", "record (a/U0)", "V-bar", "V_c", "f_c/f0", "f_s/f0",
            "alpha", "bands / 80 a", "plugs m* (Lz / m*, a)", "knee f_k (U0/a)", "f_k/f0",
            "f_k Lz/V_c", "slopes lo/hi",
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
            _fmt(c["alpha"], ".2f"), _fmt(c["bands_per_80a"], ".2f"),
            f"{_fmt(c['plug_mode'], '.2g')} ({_fmt(c['plug_spacing'], '.3g')})", fk, p(lo),
            p(sc),
            f"{_fmt(c['knee_a_lo'], '.2f')} / {_fmt(c['knee_a_hi'], '.2f')}",
            "-" if c.get("wall_time_s") is None else f"{c['wall_time_s']:.0f}",
            f"{c.get('file_bytes', 0) / 1e6:.0f}", _fmt(c["capped_fraction"], ".2f")]) + " |")
    storage = s.get("storage")
    if storage:
        lines += ["", (f"## Record and storage plan (file budget "
                  f"{s.get('budget_bytes', math.nan) / 1e9:g} GB)"), "",
                  ("Slab counts at every sample; the kymograph and the frames as often as the "
                  "budget allows (`granviz.runs.storage.plan_storage`); the same numbers are "
                  "in each run file's `/parameters/sampling` attributes."), "",
                  ("| St' | Lz | V_c planned | f_c/f0 planned | record (a/U0) | slabs | "
                  "kymograph every (a/U0) | frames every (a/U0) | projected MB | fits |"),
                  "|" + "---|" * 10]
        for r in storage.values():
            vc = r["vc_planned"]
            ok = vc is not None and math.isfinite(vc)
            lines.append("| " + " | ".join([
                _tag(r["st"]), f"{r['lz']:g}", f"{vc:.4f}" if ok else "-",
                f"{r['f_c_over_f0_planned']:.2f}" if ok else "-", f"{r['t_record']:.0f}",
                r["slab_dtype"], f"{r['kymograph_dt']:g}" if r["fits"] else "-",
                f"{r['position_dt']:g}" if r["fits"] else "-",
                f"{r['projected_bytes'] / 1e6:.0f}", "yes" if r["fits"] else "no"]) + " |")
    lines += ["", "## Verdict", ""]
    lines += [("The knees in U0/a against the return time T_r = Lz / V_c (slope -1: the "
               "period sets the knee; 0 over the longest lengths: an intrinsic scale), and "
               "against Lz itself; then every seed's f_k Lz / V_c (1 at the return frequency, "
               "2, 3 ... at its harmonics); then the same for the frequency of the "
               "spectrum's maximum below f_s, which needs no model, and for the rate m* V_c / "
               "Lz at which the kymograph's strongest spatial mode (m* plugs) passes a slab."),
              ""]
    for st, v in summary["verdicts"].items():
        lines.append(f"- St' = {st}: **{v['verdict']}** ({v['reason']}).")
        vl = v.get("against_lz")
        if vl is not None:
            lines.append(f"  - against Lz: {vl['verdict']} ({vl['reason']}).")
        by = v.get("knee_scaled_by_seed")
        if by:
            lines.append("  - f_k Lz / V_c by seed: " + "; ".join(
                f"Lz = {L}: " + (", ".join(f"{x:.2f}" for x in xs) if xs else "none resolved")
                for L, xs in by.items()) + ".")
        lines += _model_free_lines(v, "peak", "the spectrum's maximum below f_s",
                                   "peak_scaled_by_seed", "f_peak Lz / V_c", "{:.2f}")
        lines += _model_free_lines(v, "comb", "the plugs' passing rate m* V_c / Lz",
                                   "mode_by_seed", "m*", "{}")
    lines += ["", "## What it means for Table II", "", _meaning(summary["verdicts"]), ""]
    if summary.get("failed"):
        lines += ["Failed runs: " + "; ".join(f"{k}: {v}" for k, v in summary["failed"].items()),
                  ""]
    if summary.get("missing"):
        lines += ["Not run: " + ", ".join(summary["missing"]), ""]
    if summary.get("not_run_note"):
        lines += [summary["not_run_note"], ""]
    return "\n".join(lines)


def _model_free_lines(v, key, what, by_key, by_name, spec):
    """The verdict line of one model-free measure and its values by seed."""
    out = []
    vk = v.get(key)
    if vk is not None:
        out.append(f"  - {what}, against Lz / V_c: {vk['verdict']} ({vk['reason']}).")
    by = v.get(by_key)
    if by:
        out.append(f"  - {by_name} by seed: " + "; ".join(
            f"Lz = {L}: " + ", ".join(spec.format(x) for x in xs) for L, xs in by.items()
            if xs) + ".")
    return out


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
    """The knee f_k (U0/a, mean over seeds), each seed's spectral maximum and
    each seed's plug passing rate m* / T_r against the return time T_r = Lz /
    V_c per St'; the dashed line is the return frequency f = 1 / T_r itself
    (no fit)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.5, 4), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    span = []
    for st, v in summary["verdicts"].items():
        x = np.asarray(v.get("return_time", v["lz"]), dtype=float)
        y = np.asarray(v["log10_knee"], dtype=float)
        e = np.nan_to_num(np.asarray(v["log10_knee_err"], dtype=float))
        ok = np.isfinite(y) & np.isfinite(x)
        if not np.any(ok):
            continue
        line = ax.errorbar(x[ok], 10 ** y[ok], yerr=[10 ** y[ok] - 10 ** (y[ok] - e[ok]),
                                                     10 ** (y[ok] + e[ok]) - 10 ** y[ok]],
                           marker="o", capsize=3, label=f"St' = {st}: knee ({v['verdict']})")
        span += list(x[ok])
        bp = v.get("peak_scaled_by_seed") or {}
        px = [t for t, L in zip(x, v["lz"]) for _ in bp.get(f"{L:g}", [])]
        py = [q / t for t, L in zip(x, v["lz"]) for q in bp.get(f"{L:g}", [])]
        span += px
        if px:  # each seed's spectral maximum, f_peak = (f_peak Lz / V_c) / T_r
            ax.plot(px, py, ls="none", marker="s", mfc="none", ms=6,
                    color=line[0].get_color(),
                    label=f"St' = {st}: spectral maximum, each seed "
                          f"({v['peak']['verdict'] if v.get('peak') else '-'})")
        bm = v.get("mode_by_seed") or {}
        mx = [t for t, L in zip(x, v["lz"]) for _ in bm.get(f"{L:g}", [])]
        my = [m / t for t, L in zip(x, v["lz"]) for m in bm.get(f"{L:g}", [])]
        if mx:  # each seed's plug passing rate m* V_c / Lz = m* / T_r
            ax.plot(mx, my, ls="none", marker="x", ms=6, color=line[0].get_color(),
                    label=f"St' = {st}: plugs passing, m* / T_r, each seed "
                          f"({v['comb']['verdict'] if v.get('comb') else '-'})")
    if span:
        t = np.array([min(span) / 1.3, max(span) * 1.3])
        ax.plot(t, 1.0 / t, ls="--", lw=0.8, color="grey", label="return frequency V_c / Lz")
    ax.set_xscale("log")
    ax.set_yscale("log")
    from matplotlib.ticker import NullFormatter
    ax.xaxis.set_minor_formatter(NullFormatter())  # the minor labels run into each other
    ax.set_xlabel("return time Lz / V_c (a/U0)")
    ax.set_ylabel("frequency (U0/a)")
    ax.set_title("low-frequency end against the return time")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))  # off the points
    return fig


def kymograph_figure(path, t_window=None):
    """Kymograph (density over z and t) of one run file: the last ``t_window`` a/U0."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from granviz.analysis.density import smooth_kymograph
    from granviz.runs.runfile import open_run

    with open_run(path) as rf:
        params, dt_k = rf.params, rf.kymograph_dt
        n_rows = rf.n_kymograph_rows
        lz = float(params.box[2])
        t_window = 3.0 * lz / 0.1 if t_window is None else float(t_window)
        rows = max(1, min(n_rows, int(t_window / dt_k)))
        stride = max(1, rows // 1500)
        k = rf.h5["observables/kymograph/value"][n_rows - rows:n_rows:stride]
        t0 = float(rf.kymograph_times[n_rows - rows])
    k = smooth_kymograph(k, lz / k.shape[1], SLAB_HEIGHT)
    fig = Figure(figsize=(10, 4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    im = ax.imshow(k.T, origin="lower", aspect="auto", cmap="magma",
                   extent=[t0, t0 + rows * dt_k, 0, lz])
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
        "position_every": {_cell_key(s): s.grid.position_every for s in specs},
        "t_end": {s.key: s.t_end for s in specs},
        "budget_bytes": specs[0].storage.budget_bytes,
        "storage": {_cell_key(s): _storage_row(s) for s in specs},
        "wall_time_s": _time.perf_counter() - wall0, "z": float(z)}
    return summary


def _cell_key(spec):
    return f"st{_tag(spec.st)}_lz{spec.lz:g}"


def _storage_row(spec):
    """The record and storage plan of one (St', Lz) as plain numbers."""
    st = spec.storage
    return {"st": spec.st, "lz": spec.lz, "n": int(spec.params.n), "t_end": spec.t_end,
            "t_record": round(spec.t_end - spec.t_skip, 6), "vc_planned": spec.vc_planned,
            "f_c_over_f0_planned": (spec.vc_planned / spec.lz * (spec.t_end - spec.t_skip))
            if math.isfinite(spec.vc_planned) else math.nan,
            **st.to_dict()}


def pipe_length_plan(out_dir, lengths=DEFAULT_LENGTHS, st_values=DEFAULT_ST, seeds=3,
                     overrides=None, f0_factor=4.0, t_record=None, t_skip=T_SKIP,
                     budget_bytes=DEFAULT_BUDGET, n_workers=2, vc_guess=None, hours=None,
                     f0_target=8.0):
    """The study's runs, record lengths, storage and estimated cost; nothing is run.

    Parameters are those of :func:`run_pipe_length`.

    Returns
    -------
    dict
        ``rows`` (one per St' and Lz: :func:`_storage_row` plus ``vc_rule``,
        ``seeds``, ``ms_per_sample`` (fastest, median; :func:`cost_per_sample`),
        ``wall_s_per_run`` (the same two)), ``settings``, ``total_core_s``
        (fastest, median), ``wall_s`` on ``n_workers`` (longest runs first onto
        the least loaded worker; fastest, slowest), ``refused`` (keys whose file
        would exceed the budget; left out of the totals), ``over_time`` (cells
        :func:`fit_time_budget` leaves out for ``hours``; also left out).
    """
    specs = pipe_length_specs(out_dir, lengths, st_values, seeds, overrides, f0_factor,
                              t_record, t_skip, vc_guess=vc_guess, budget_bytes=budget_bytes)
    fitting = [s for s in specs if s.storage.fits]
    kept, over_time = fit_time_budget(fitting, hours, n_workers)
    longer = _longer_records(out_dir, lengths, st_values, seeds, overrides, f0_factor,
                             f0_target, t_record, t_skip, budget_bytes, vc_guess)
    kept, upgraded = upgrade_records(kept, longer, hours, n_workers)
    chosen = {s.key: s for s in kept}
    rows, seen = [], set()
    for s in specs:
        key = _cell_key(s)
        if key in seen:
            continue
        seen.add(key)
        s = chosen.get(s.key, s)
        r = _storage_row(s)
        r["f0_factor"] = float(f0_target if key in upgraded else f0_factor)
        r["key"] = key
        r["seeds"] = int(seeds)
        r["vc_rule"] = ("fixed record (--t-record)" if t_record is not None else
                        "given V_c" if vc_guess is not None else planned_vc(s.lz, s.st)[1])
        r["ms_per_sample"] = list(cost_per_sample(s.lz, s.st))
        r["wall_s_per_run"] = list(run_cost_s(s))
        r["over_time"] = key in over_time
        rows.append(r)
    runnable = [r for r in rows if r["fits"] and not r["over_time"]]
    walls = [_lpt_wall([r["wall_s_per_run"][col] for r in runnable for _ in range(r["seeds"])],
                       n_workers) for col in (0, 1)]
    p0 = specs[0].params
    return {"schema": "granviz.pipe_length_plan", "schema_version": 2, "rows": rows,
            "refused": [r["key"] for r in rows if not r["fits"]],
            "over_time": sorted(over_time), "upgraded": upgraded, "hours": hours,
            "time_note": _time_note(over_time, hours, n_workers) if hours else "",
            "total_core_s": [sum(r["wall_s_per_run"][c] * r["seeds"] for r in runnable)
                             for c in (0, 1)],
            "wall_s": walls, "n_workers": int(n_workers),
            "settings": {"lengths": [float(v) for v in lengths],
                         "st_values": [float(v) for v in st_values], "seeds": int(seeds),
                         "f0_factor": float(f0_factor),
                         "f0_target": None if f0_target is None else float(f0_target),
                         "t_record": t_record,
                         "t_skip": float(t_skip), "budget_bytes": float(budget_bytes),
                         "hydro": p0.hydro, "dt": p0.dt, "r_lub": p0.r_lub,
                         "hydro_every": p0.hydro_every}}


def _hours(s):
    return f"{s / 3600:.2f} h" if s >= 360 else f"{s / 60:.1f} min" if s >= 60 else f"{s:.0f} s"


def plan_markdown(plan):
    """The plan of :func:`pipe_length_plan` as Markdown (printed by ``--plan``)."""
    st = plan["settings"]
    lines = ["# Pipe-length study: plan (nothing run)", "",
             (f"Record: f0 <= f_c / {st['f0_factor']:g} "
              f"(f_c / {st.get('f0_target') or st['f0_factor']:g} "
              "for the cells the time budget still allows, cheapest first: the column "
              "'f0 <= f_c /') with f_c = V_c / Lz from a conservative "
             "V_c per Lz (the slowest seed measured at the longest measured length up to Lz, "
             "lowered for longer pipes by the steepest power law in Lz measured at that St'; "
             f"see `planned_vc`), after a transient of {st['t_skip']:g} a/U0. "
             f"File budget {st['budget_bytes'] / 1e9:g} GB: slab counts (4 a) at every sample "
             "of 0.3 a/U0; the kymograph (1 a bins, float64) and the frames (positions and "
             "velocities) as often as the budget allows (`granviz.runs.storage.plan_storage`). "
             "Wall time from measured costs per sample at the `auto` 5 % settings "
             "(fastest / slowest of 3 windows, `COST_MS_PER_SAMPLE`; St' = 10's slowest "
             "is its plug)."), "",
             ("| St' | Lz | N | V_c planned | rule | f0 <= f_c / | record (a/U0) | run (a/U0) | "
             "samples | slabs | kymograph every (a/U0) | frames every (a/U0) | projected MB | "
             "fits | ms / sample | core time / run | in the time budget |"),
             "|" + "---|" * 17]
    for r in plan["rows"]:
        vc = "-" if not math.isfinite(r["vc_planned"]) else f"{r['vc_planned']:.4f}"
        lines.append("| " + " | ".join([
            _tag(r["st"]), f"{r['lz']:g}", str(r["n"]), vc, r["vc_rule"],
            "-" if st.get("t_record") is not None else f"{r['f0_factor']:g}",
            f"{r['t_record']:.0f}", f"{r['t_end']:.0f}", str(r["n_samples"]), r["slab_dtype"],
            f"{r['kymograph_dt']:g}" if r["fits"] else "-",
            f"{r['position_dt']:g}" if r["fits"] else "-",
            f"{r['projected_bytes'] / 1e6:.0f}", "yes" if r["fits"] else "**no**",
            f"{r['ms_per_sample'][0]:.3g} / {r['ms_per_sample'][1]:.3g}",
            f"{_hours(r['wall_s_per_run'][0])} / {_hours(r['wall_s_per_run'][1])}",
            "**no**" if r["over_time"] else "yes"]) + " |")
    lines += ["", (f"{st['seeds']} seed(s) per row; runs within the budgets: total "
              f"{_hours(plan['total_core_s'][0])} / "
              f"{_hours(plan['total_core_s'][1])} of one core; on {plan['n_workers']} workers "
              f"about {_hours(plan['wall_s'][0])} / {_hours(plan['wall_s'][1])} "
              "(fastest / slowest cost).")]
    if plan.get("time_note"):
        lines += ["", plan["time_note"]]
    if plan["refused"]:
        lines += ["", "Over the budget, refused by a run: " + ", ".join(plan["refused"])
                  + " (the slab series alone, or with the coarsest kymograph and frames, "
                  "exceeds it)."]
    return "\n".join(lines) + "\n"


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
                    t_record=None, t_skip=T_SKIP, z=2.0, budget_bytes=DEFAULT_BUDGET,
                    hours=None, n_workers=2, f0_target=8.0):
    """Analyse the finished run files of the study in ``out_dir`` (no simulation).

    Every run of :func:`pipe_length_specs` whose complete file is present
    with at least the minimum record (f0 <= f_c / ``f0_factor``) is analysed
    in this process, also where the plan gives it a longer record
    (``f0_target``) or the time budget leaves its cell out (a cell run
    before, or on its own with ``--no-time-budget``); what it analyses is the
    file's own record.  The other runs are listed under ``missing``, but for
    the cells :func:`fit_time_budget` leaves out for ``hours`` on
    ``n_workers`` with no run analysed (``not_run``).  Writes the outputs
    (:func:`write_outputs`).

    Returns
    -------
    dict
        The summary, with ``paths``.
    """
    wall0 = _time.perf_counter()
    specs = pipe_length_specs(out_dir, lengths, st_values, seeds, overrides, f0_factor,
                              t_record, t_skip, budget_bytes=budget_bytes)
    specs, over_time = fit_time_budget(specs, hours, n_workers)
    specs, _ = upgrade_records(specs, _longer_records(
        out_dir, lengths, st_values, seeds, overrides, f0_factor, f0_target, t_record, t_skip,
        budget_bytes), hours, n_workers)
    planned = {s.key: s for s in specs}
    base = pipe_length_specs(out_dir, lengths, st_values, seeds, overrides, f0_factor,
                             t_record, t_skip, budget_bytes=budget_bytes)
    runs = []
    for b in base:
        s = planned.get(b.key, b)
        st = file_state(s.path) if os.path.exists(s.path) else None
        # the minimum record is b's: a file extended towards f0_target, or one of a
        # cell the budget now leaves out, counts once it is finished that far
        if st is None or st[0] != s.params or not st[1] or st[2] < b.t_end - 1e-9:
            continue
        r = {"key": s.key, "st": s.st, "lz": s.lz, "seed": s.seed, "status": "skipped",
             "file_bytes": os.path.getsize(s.path)}
        r.update(analyze_pipe_run(s.path, t_skip=s.t_skip))
        runs.append(r)
    summary = _finish_summary(runs, specs or base, lengths, st_values, seeds, f0_factor,
                              t_skip, t_record, hydro_label, accuracy_note, z, wall0)
    if not specs:
        summary["missing"] = []  # every cell is left out: over_time lists them
    seen = {f"st{_tag(r['st'])}_lz{r['lz']:g}" for r in runs}
    done = {r["key"] for r in runs}
    for key, cell in over_time.items():
        if key in seen:  # a left-out cell with runs: its absent seeds are missing
            summary["missing"] += [f"{key}_seed{k}" for k in range(int(seeds))
                                   if f"{key}_seed{k}" not in done]
    over_time = {k: v for k, v in over_time.items() if k not in seen}
    summary["not_run"] = over_time
    summary["not_run_note"] = _time_note(over_time, hours, n_workers) if hours else ""
    summary["failed"] = {}
    summary["paths"] = write_outputs(out_dir, summary)
    return summary


def run_pipe_length(out_dir, lengths=DEFAULT_LENGTHS, st_values=DEFAULT_ST, seeds=3,
                    overrides=None, hydro_label=None, accuracy_note=None, f0_factor=4.0,
                    t_record=None, t_skip=T_SKIP, scheduler=None, n_workers=2, retries=3,
                    progress=True, z=2.0, on_submit=None, budget_bytes=DEFAULT_BUDGET,
                    hours=None, f0_target=8.0):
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
    budget_bytes : float
        Size each run file should stay within; a (St', Lz) whose plan does not
        fit is a ValueError before anything runs.
    hours : float, optional
        Wall-time budget of the whole study on ``n_workers``: the costliest
        (St', Lz) are left out until the projected time fits
        (:func:`fit_time_budget`); they are listed under ``not_run``.
    f0_target : float, optional
        Longer record where the budget allows: f0 <= f_c / f0_target instead of
        f_c / f0_factor, cheapest cells first (:func:`upgrade_records`; None or
        ``f0_factor`` for none).

    Returns
    -------
    dict
        The summary with ``settings``, ``failed``, ``paths``.
    """
    if isinstance(retries, bool) or not isinstance(retries, (int, np.integer)) or retries < 0:
        raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
    specs = pipe_length_specs(out_dir, lengths, st_values, seeds, overrides, f0_factor,
                              t_record, t_skip, budget_bytes=budget_bytes)
    over = sorted({_cell_key(s): s.storage for s in specs if not s.storage.fits}.items())
    if over:
        key, st = over[0]
        raise ValueError(
            f"{len(over)} (St', Lz) over the file budget of {st.budget_bytes / 1e9:g} GB, e.g. "
            f"{key}: {st.projected_bytes / 1e9:.2f} GB projected (slab series "
            f"{st.samples_bytes / 1e9:.2f} GB); raise --budget, shorten the record or "
            "leave the length out (see --plan)")
    specs, over_time = fit_time_budget(specs, hours, n_workers)
    if not specs:
        raise ValueError(f"no run fits the time budget of {hours:g} h: raise --hours")
    specs, _ = upgrade_records(specs, _longer_records(
        out_dir, lengths, st_values, seeds, overrides, f0_factor, f0_target, t_record, t_skip,
        budget_bytes), hours, n_workers)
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
    summary["not_run"] = over_time
    summary["not_run_note"] = _time_note(over_time, hours, n_workers) if hours else ""
    summary["scheduler"] = address
    summary["workers_seen"] = workers_seen
    summary["failed"] = failed
    summary["attempts"] = attempts
    paths = write_outputs(out_dir, summary)
    summary["paths"] = paths
    return summary
