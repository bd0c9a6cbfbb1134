"""The sampling grid: when a run is sampled, and the rows a sample gives.

One model for every place that turns a running simulation into rows: the
run loop (:mod:`granviz.runs.runner`), the run-file writer
(:class:`granviz.runs.runfile.RunWriter`), the dashboard's worker and its
save, and the benchmarks.

The grid (:class:`SamplingGrid`, frozen) holds

- the sampling interval ``dt_sample`` (a/U0). The paper's is 0.3: Table II
  of Ichiki (1995) gives f_c/f0 and f_s/f0 with f0 = 1/(16384 dt_s), and
  its V_c, V-bar and frequencies agree with dt_s = 0.29-0.33;
- the slabs of the density series (``n_slabs`` across the cell's z; the
  paper's 20 sub cells of height 4 in the 80-a cell) and the bins of the
  kymograph (``n_bins``, 1 a each), with their density rules ("count":
  centres per slab; "volume": sphere volume per slab, see
  :func:`granviz.analysis.density.slab_density`);
- how often particle frames are kept (``position_every``, a/U0), how
  often a kymograph row is kept (``kymograph_every``, a/U0; default every
  sample) and how often the run file is flushed with a checkpoint
  (``flush_every``, a/U0);
- how the slab series is stored (``compact_slabs``: count-rule slabs as
  the smallest unsigned integer type that holds N, exact) and the file
  budget the intervals were chosen for (``budget_bytes``, informational;
  :func:`granviz.runs.storage.plan_storage` chooses them);
- how long one compiled stepping call should last (``chunk_seconds``) and
  the most samples in one (``max_chunk``).

:meth:`SamplingGrid.plan` turns the intervals into whole numbers of steps
and samples for a time step dt (:class:`SamplingPlan`); dt must divide
``dt_sample``. Sample i lies at time ``i * dt_sample`` and step
``i * sample_every``; sample 0 is the initial configuration.

:func:`sample_rows` turns what :meth:`sim.Simulation.step_sampled` returns
(positions and velocities after each sample) into the rows that are
stored: slab density, V-bar (mean downward speed) and the collision count
of each sample, the kymograph rows of the samples on the
``kymograph_every`` grid and the particle frames on the ``position_every``
grid (:class:`SampleRows`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["DT_SAMPLE", "SamplingGrid", "SamplingPlan", "SampleRows", "sampling_plan",
           "sample_rows", "frame_rows_of", "kymo_rows_of", "n_samples_for"]

#: Sampling interval of the observables, a/U0 (the paper's; see the module docstring).
DT_SAMPLE = 0.3

_RULES = ("count", "volume")


@dataclass(frozen=True)
class SamplingPlan:
    """Sampling intervals in steps and samples (see :meth:`SamplingGrid.plan`).

    Attributes
    ----------
    dt, dt_sample : float
        Time step and sampling interval, a/U0.
    sample_every : int
        Steps per sample.
    position_every : int
        Samples per particle frame.
    flush_every : int
        Samples per flush.
    kymograph_every : int
        Samples per kymograph row (1: every sample).
    """

    dt: float
    dt_sample: float
    sample_every: int
    position_every: int
    flush_every: int
    kymograph_every: int = 1


def _ratio(name, value, unit, unit_name):
    r = value / unit
    k = int(round(r))
    if k < 1 or abs(k * unit - value) > 1e-9 * value:
        raise ValueError(
            f"{name} = {value:g} must be a whole multiple of {unit_name} = {unit:g} "
            f"(ratio {r:.6g})")
    return k


def sampling_plan(dt, dt_sample=DT_SAMPLE, position_every=1.5, flush_every=30.0,
                  kymograph_every=None):
    """Turn time intervals into whole numbers of steps and samples.

    Parameters
    ----------
    dt : float
        Simulation time step, a/U0.
    dt_sample : float
        Sampling interval of the observables, a/U0.
    position_every : float
        Interval between stored particle frames, a/U0; a multiple of dt_sample.
    flush_every : float
        Interval between flushes (and checkpoints), a/U0; a multiple of
        dt_sample.
    kymograph_every : float, optional
        Interval between kymograph rows, a/U0; a multiple of dt_sample
        (default dt_sample: every sample).

    Returns
    -------
    SamplingPlan

    Raises
    ------
    ValueError
        If dt does not divide dt_sample (the message suggests time steps that
        do), or an interval is not a multiple of dt_sample.
    """
    dt, dt_sample = float(dt), float(dt_sample)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    if not (dt_sample > 0 and math.isfinite(dt_sample)):
        raise ValueError(f"dt_sample must be a positive number, got {dt_sample!r}")
    r = dt_sample / dt
    m = int(round(r))
    if m < 1 or abs(m * dt - dt_sample) > 1e-9 * dt_sample:
        lo = max(1, math.floor(r))
        ok = sorted({dt_sample / k for k in (lo, lo + 1)})
        raise ValueError(
            f"dt = {dt:g} does not divide the sampling interval dt_sample = {dt_sample:g} "
            f"(ratio {r:.6g}); choose dt = dt_sample/k, e.g. "
            + " or ".join(f"{x:.6g}" for x in ok))
    p = _ratio("position_every", float(position_every), dt_sample, "dt_sample")
    fl = _ratio("flush_every", float(flush_every), dt_sample, "dt_sample")
    k = 1 if kymograph_every is None else _ratio("kymograph_every", float(kymograph_every),
                                                  dt_sample, "dt_sample")
    return SamplingPlan(dt=dt, dt_sample=dt_sample, sample_every=m, position_every=p,
                        flush_every=fl, kymograph_every=k)


def n_samples_for(t_end, dt_sample):
    """Index of the last sample of a run to ``t_end``: ceil(t_end / dt_sample)."""
    return int(math.ceil(float(t_end) / dt_sample - 1e-9))


@dataclass(frozen=True)
class SamplingGrid:
    """What is sampled, how often, and in what pieces (module docstring).

    Parameters
    ----------
    dt_sample : float
        Sampling interval, a/U0 (> 0).
    n_slabs : int
        Slabs of the density series across z (>= 1).
    n_bins : int
        Bins of the kymograph across z (>= 1).
    slab_rule, kymograph_rule : {"count", "volume"}
        Density rules of the slab series and of the kymograph.
    position_every : float
        Interval of stored particle frames, a/U0 (a multiple of dt_sample).
    flush_every : float
        Simulated time between flushes and checkpoints of a run file, a/U0
        (a multiple of dt_sample). A flush costs a few ms: at ~1000 a/U0 per
        wall-second every 30 a/U0 took a sixth of the run.
    chunk_seconds : float
        Wall seconds of stepping per compiled call, s (a loop checks for
        stop signals and its clock between calls).
    max_chunk : int
        Most samples in one compiled call.
    kymograph_every : float, optional
        Interval of stored kymograph rows, a/U0 (a multiple of dt_sample;
        default None: every sample, as the paper's runs store it).
    compact_slabs : bool
        Store the slab series as the smallest unsigned integer type that
        holds N (uint8 up to N = 255, else uint16 or uint32): exact for the
        "count" rule, which it needs; readers get float64 back. Default
        False: float64, as the paper's runs store it.
    budget_bytes : float, optional
        The run-file size the intervals were chosen for, bytes (recorded in
        the run file; nothing enforces it).
    """

    dt_sample: float = DT_SAMPLE
    n_slabs: int = 20
    n_bins: int = 80
    slab_rule: str = "count"
    kymograph_rule: str = "volume"
    position_every: float = 1.5
    flush_every: float = 300.0
    chunk_seconds: float = 0.05
    max_chunk: int = 256
    kymograph_every: float | None = None
    compact_slabs: bool = False
    budget_bytes: float | None = None

    def __post_init__(self):
        for name in ("dt_sample", "position_every", "flush_every", "chunk_seconds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) \
                    or not (math.isfinite(v) and v > 0):
                raise ValueError(f"SamplingGrid.{name} must be a positive number, got {v!r}")
        for name in ("n_slabs", "n_bins", "max_chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"SamplingGrid.{name} must be an integer >= 1, got {v!r}")
        for name in ("slab_rule", "kymograph_rule"):
            if getattr(self, name) not in _RULES:
                raise ValueError(f"SamplingGrid.{name} must be one of {_RULES}, "
                                 f"got {getattr(self, name)!r}")
        for name in ("kymograph_every", "budget_bytes"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool)
                                  or not isinstance(v, (int, float, np.number))
                                  or not (math.isfinite(v) and v > 0)):
                raise ValueError(f"SamplingGrid.{name} must be a positive number or None, "
                                 f"got {v!r}")
        if type(self.compact_slabs) not in (bool, np.bool_):
            raise ValueError(f"SamplingGrid.compact_slabs must be True or False, "
                             f"got {self.compact_slabs!r}")
        if self.compact_slabs and self.slab_rule != "count":
            raise ValueError("SamplingGrid.compact_slabs needs slab_rule 'count' (integer "
                             f"counts), got {self.slab_rule!r}")

    def replace(self, **changes):
        """A copy with ``changes`` applied (validated again)."""
        return replace(self, **changes)

    def plan(self, dt):
        """The grid in steps and samples for time step ``dt`` (:func:`sampling_plan`)."""
        return sampling_plan(dt, self.dt_sample, self.position_every, self.flush_every,
                             self.kymograph_every)

    @classmethod
    def from_run_file(cls, sampling, **overrides):
        """The grid of a run file's ``sampling`` attributes (intervals in samples there).

        Files written before the kymograph interval, the slab dtype or the
        budget were recorded have a kymograph row every sample, float64 slabs
        and no budget.
        """
        dt_s = float(sampling["dt_sample"])
        k = int(sampling.get("kymograph_every", 1))
        budget = sampling.get("budget_bytes")
        kw = dict(dt_sample=dt_s, n_slabs=int(sampling["n_slabs"]),
                  n_bins=int(sampling["n_bins"]), slab_rule=str(sampling["slab_rule"]),
                  kymograph_rule=str(sampling["kymograph_rule"]),
                  position_every=int(sampling["position_every"]) * dt_s,
                  kymograph_every=None if k == 1 else k * dt_s,
                  compact_slabs=str(sampling.get("slab_dtype", "float64")) != "float64",
                  budget_bytes=None if budget is None else float(budget))
        kw.update(overrides)
        return cls(**kw)


@dataclass(frozen=True)
class SampleRows:
    """The stored rows of consecutive samples ``index[0], index[0] + 1, ...``.

    Attributes
    ----------
    index, step : (k,) int arrays
        Sample numbers and simulation steps.
    time : (k,) float array
        ``index * dt_sample``, a/U0.
    slab : (k, n_slabs) float array
        Slab density of each sample.
    kymo : (m, n_bins) float array
        Kymograph rows of the samples on the ``kymograph_every`` grid.
    v_bar : (k,) float array
        Mean downward speed of the spheres, U0.
    n_collisions : (k,) int array
        Contact events since t = 0.
    kymo_rows : (m,) int array
        Positions in ``0..k-1`` of the samples that have a kymograph row
        (all of them when ``kymograph_every`` is one sample).
    frame_rows : (f,) int array
        Positions in ``0..k-1`` of the samples that are also particle frames.
    positions, velocities : (f, N, 3) float arrays
        Those frames, a and U0.
    """

    index: np.ndarray
    step: np.ndarray
    time: np.ndarray
    slab: np.ndarray
    kymo: np.ndarray
    v_bar: np.ndarray
    n_collisions: np.ndarray
    kymo_rows: np.ndarray
    frame_rows: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray

    def __len__(self):
        return len(self.index)

    def sample_columns(self):
        """The sample rows as a dict of columns (index, step, time, slab, kymo, v_bar,
        n_collisions); only for a kymograph row at every sample."""
        if len(self.kymo_rows) != len(self.index):
            raise ValueError("sample_columns needs a kymograph row at every sample; these "
                             "rows keep one every few samples (use kymo_rows)")
        return {"index": self.index, "step": self.step, "time": self.time, "slab": self.slab,
                "kymo": self.kymo, "v_bar": self.v_bar, "n_collisions": self.n_collisions}

    def frame_columns(self):
        """The frames as a dict of columns (index, step, time, positions, velocities)."""
        j = self.frame_rows
        return {"index": self.index[j], "step": self.step[j], "time": self.time[j],
                "positions": self.positions, "velocities": self.velocities}


def frame_rows_of(first, k, plan):
    """Positions in ``0..k-1`` of the samples ``first, ..., first + k - 1`` that are frames."""
    return np.flatnonzero(np.arange(first, first + k) % plan.position_every == 0)


def kymo_rows_of(first, k, plan):
    """Positions in ``0..k-1`` of the samples ``first, ..., first + k - 1`` with a
    kymograph row."""
    if plan.kymograph_every == 1:
        return np.arange(k)
    return np.flatnonzero(np.arange(first, first + k) % plan.kymograph_every == 0)


def sample_rows(z, vz, step, n_collisions, first, grid, plan, lz, positions=None,
                velocities=None):
    """Rows of ``k`` consecutive samples starting at sample ``first``.

    Parameters
    ----------
    z, vz : (k, N) float arrays
        Heights (a) and vertical velocities (U0) of the spheres at each sample.
    step, n_collisions : (k,) int arrays
        Simulation step and collision count of each sample.
    first : int
        Sample number of the first row.
    grid : SamplingGrid
    plan : SamplingPlan
        ``grid.plan(dt)`` (passed in: a loop makes it once).
    lz : float
        Cell length along z, a.
    positions, velocities : (k, N, 3) or (f, N, 3) float arrays, optional
        States of every sample, or of the ``f`` frame samples only
        (:func:`frame_rows_of`: a caller that queues samples keeps just those).

    Returns
    -------
    SampleRows

    Notes
    -----
    Kymograph rows are computed only for the samples on the
    ``kymograph_every`` grid (each row is the one of that sample alone).
    The density rules treat samples independently, so a batch gives the
    rows one call per sample would, bitwise. V-bar is ``-np.mean`` along the
    rows of a C-contiguous copy of vz: numpy then sums each row pairwise, as
    ``-np.mean(vz[j])`` does, bitwise (tested); a reduction over a strided
    array may add in another order.
    """
    from granviz.analysis.density import kymograph, slab_density

    z = np.asarray(z, dtype=float)
    vz = np.asarray(vz, dtype=float)
    k = z.shape[0]
    index = np.arange(first, first + k)
    frame_rows = frame_rows_of(first, k, plan)
    kymo_rows = kymo_rows_of(first, k, plan)
    if positions is not None:
        pos, vel = np.asarray(positions), np.asarray(velocities)
        if len(pos) != len(frame_rows):
            pos, vel = pos[frame_rows], vel[frame_rows]
    else:
        pos = vel = np.zeros((0, z.shape[1] if z.ndim == 2 else 0, 3))
    return SampleRows(
        index=index, step=np.asarray(step, dtype=np.int64), time=index * plan.dt_sample,
        slab=slab_density(z, lz, n_slabs=grid.n_slabs, rule=grid.slab_rule),
        kymo=(kymograph(z if len(kymo_rows) == k else z[kymo_rows], lz, n_bins=grid.n_bins,
                        rule=grid.kymograph_rule) if len(kymo_rows)
              else np.zeros((0, grid.n_bins))),
        v_bar=-np.mean(np.ascontiguousarray(vz), axis=1),
        n_collisions=np.asarray(n_collisions, dtype=np.int64),
        kymo_rows=kymo_rows, frame_rows=frame_rows, positions=pos, velocities=vel)
