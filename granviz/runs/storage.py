"""How much a run file takes, and the sampling intervals that keep it within a budget.

A run file (:mod:`granviz.runs.runfile`) grows by fixed rows: the slab
series, V-bar and the collision count at every sample, a kymograph row
every ``kymograph_every`` samples and a particle frame (positions,
velocities, box edges) every ``position_every`` samples.
:func:`projected_file_bytes` adds them up the way HDF5 stores them: each
resizable dataset in whole chunks of :data:`CHUNK_BYTES`
(the last chunk of each is allocated in full), plus the file's metadata
and the two checkpoint slots (:data:`BASE_BYTES`, :data:`KYMOGRAPH_TIME_BYTES`,
:data:`CHUNK_INDEX_BYTES`, measured).

:func:`plan_storage` chooses the intervals for a run of (Lz, N, t_end,
dt_sample) under a budget. The slab series stays at every sample (the
spectra need it), stored as integer counts (exact); then, of what the
budget leaves:

- if the kymograph at every sample and the frames at the grid's finest
  interval (``position_every``) both fit, that is the plan (a paper-size
  run keeps every row);
- otherwise each of the two gets half; one that needs less than its half
  at its finest interval keeps that interval and passes the rest to the
  other, which coarsens its interval until it fits.

The kymograph is stored, not recomputed from the frames: a kymograph row
(8 Lz bytes) is 6 N / Lz = 2.25 times smaller than a frame of positions
and velocities (48 N bytes at N = 0.375 Lz), so for V_c, which needs rows
a few a/U0 apart, stored rows cost less than frames that often. Its rows
are float64, as at every sample, because the volume rule's values are not
whole numbers (float32 would not be exact).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from granviz.runs.sampling import DT_SAMPLE, SamplingGrid, n_samples_for

__all__ = ["BASE_BYTES", "CHUNK_BYTES", "CHUNK_INDEX_BYTES", "DEFAULT_BUDGET",
           "KYMOGRAPH_TIME_BYTES", "StoragePlan", "chunk_rows", "plan_storage",
           "projected_file_bytes", "slab_dtype_for"]

#: Target size of one HDF5 chunk of a run file, in bytes (chunk rows = this // row bytes).
CHUNK_BYTES = 64 * 1024

#: Default budget of one run file, bytes (the long-pipe study's "about 1 GB").
DEFAULT_BUDGET = 1.0e9

#: Bytes of a run file besides its chunks: HDF5 superblock, groups, attributes,
#: dataset headers, the commit record and the two checkpoint slots of
#: ``Simulation.get_state()`` (with :data:`CHUNK_INDEX_BYTES` and 96 bytes per
#: sphere for the checkpoint's (N, 2) arrays in two slots), measured on run
#: files of 201 to 10001 samples at N = 30, 60 and 120 (hydro none and sd).
BASE_BYTES = 70_000

#: Extra header bytes when the kymograph has its own step and time datasets
#: (kymograph_every > 1), measured as above.
KYMOGRAPH_TIME_BYTES = 11_000

#: Index bytes per allocated chunk (HDF5 version-1 B-tree), measured: 52 B per
#: chunk on a file of 665 chunks.
CHUNK_INDEX_BYTES = 52


def slab_dtype_for(n, compact):
    """Storage dtype of the slab series of N spheres: float64, or (``compact``) the
    smallest unsigned integer type that holds N (a slab holds at most N centres)."""
    if not compact:
        return np.dtype(np.float64)
    for t in (np.uint8, np.uint16, np.uint32):
        if int(n) <= np.iinfo(t).max:
            return np.dtype(t)
    return np.dtype(np.uint64)


def chunk_rows(row_shape, dtype, chunk_bytes=CHUNK_BYTES):
    """Rows of one HDF5 chunk of a resizable run-file dataset: ``chunk_bytes //
    row bytes``, at least 1."""
    row_bytes = int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    return max(1, chunk_bytes // max(1, row_bytes))


def _dataset_bytes(rows, row_shape, dtype, chunk_bytes):
    """(bytes, chunks) of a resizable dataset of ``rows`` rows in whole chunks."""
    cr = chunk_rows(row_shape, dtype, chunk_bytes)
    n_chunks = -(-int(rows) // cr)
    row_bytes = int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    return n_chunks * cr * row_bytes, n_chunks


def projected_file_bytes(n, n_slabs, n_bins, n_samples, kymograph_every=1, position_every=1,
                         slab_dtype=np.float64, n_wall=0, chunk_bytes=CHUNK_BYTES):
    """Size of a complete run file of ``n_samples`` stored samples, bytes.

    Parameters
    ----------
    n : int
        Mobile spheres N.
    n_slabs, n_bins : int
        Columns of the slab series and of the kymograph.
    n_samples : int
        Stored samples, the one at t = 0 included (``n_samples_for(t_end,
        dt_sample) + 1``).
    kymograph_every, position_every : int
        Samples between kymograph rows and between particle frames.
    slab_dtype : numpy dtype
        Storage dtype of the slab series.
    n_wall : int
        Fixed wall spheres.
    chunk_bytes : int
        Target chunk size of the run file.

    Returns
    -------
    dict
        ``samples``, ``kymograph``, ``frames`` (bytes of each part, whole
        chunks), ``overhead`` (metadata, checkpoints, chunk index), ``total``;
        ``n_samples``, ``n_kymograph_rows``, ``n_frames``.
    """
    n, ns = int(n), int(n_samples)
    k, p = int(kymograph_every), int(position_every)
    if ns < 1 or k < 1 or p < 1 or n < 1:
        raise ValueError(f"n, n_samples, kymograph_every and position_every must be >= 1, "
                         f"got {n}, {ns}, {k}, {p}")
    nk, nf = -(-ns // k), -(-ns // p)
    parts = {"samples": 0, "kymograph": 0, "frames": 0}
    chunks = 0
    f8, i8 = np.float64, np.int64
    items = [("samples", ns, (), i8), ("samples", ns, (), f8),          # step, time
             ("samples", ns, (int(n_slabs),), slab_dtype),
             ("samples", ns, (), f8), ("samples", ns, (), i8),          # v_bar, n_collisions
             ("kymograph", nk, (int(n_bins),), f8),
             ("frames", nf, (), i8), ("frames", nf, (), f8),            # step, time
             ("frames", nf, (n, 3), f8), ("frames", nf, (n, 3), f8),    # positions, velocities
             ("frames", nf, (3,), f8)]                                  # box edges
    if k > 1:
        items += [("kymograph", nk, (), i8), ("kymograph", nk, (), f8)]
    for part, rows, shape, dtype in items:
        b, c = _dataset_bytes(rows, shape, dtype, chunk_bytes)
        parts[part] += b
        chunks += c
    overhead = (BASE_BYTES + (KYMOGRAPH_TIME_BYTES if k > 1 else 0) + 96 * n
                + 24 * int(n_wall) + CHUNK_INDEX_BYTES * chunks)
    return {**parts, "overhead": overhead, "total": sum(parts.values()) + overhead,
            "n_samples": ns, "n_kymograph_rows": nk, "n_frames": nf}


@dataclass(frozen=True)
class StoragePlan:
    """Sampling intervals of a run file and its projected size (:func:`plan_storage`).

    Attributes
    ----------
    lz : float
        Pipe length, a.
    n : int
        Spheres.
    t_end, dt_sample : float
        Run length and sampling interval, a/U0.
    budget_bytes : float
    n_samples : int
        Stored samples (t = 0 included).
    n_slabs, n_bins : int
    slab_dtype : str
        Storage dtype of the slab series.
    kymograph_every, position_every : int
        Samples between kymograph rows and between frames.
    kymograph_dt, position_dt : float
        The same in a/U0.
    samples_bytes, kymograph_bytes, frames_bytes, overhead_bytes, projected_bytes : int
        Projected parts and total (:func:`projected_file_bytes`).
    fits : bool
        ``projected_bytes <= budget_bytes``.
    grid : SamplingGrid
        The grid to run with (intervals, compact slabs, budget).
    """

    lz: float
    n: int
    t_end: float
    dt_sample: float
    budget_bytes: float
    n_samples: int
    n_slabs: int
    n_bins: int
    slab_dtype: str
    kymograph_every: int
    position_every: int
    kymograph_dt: float
    position_dt: float
    samples_bytes: int
    kymograph_bytes: int
    frames_bytes: int
    overhead_bytes: int
    projected_bytes: int
    fits: bool
    grid: SamplingGrid

    def to_dict(self):
        """Plain numbers (the grid left out): for JSON and Markdown."""
        d = asdict(self)
        d.pop("grid")
        return d


def _smallest_interval(lo, rows_bytes, budget, hi):
    """Smallest interval k >= lo whose rows fit ``budget`` (bytes(k) is non-increasing);
    ``hi`` when none does."""
    if rows_bytes(lo) <= budget:
        return lo
    if rows_bytes(hi) > budget:
        return hi
    a, b = lo, hi  # bytes(a) > budget >= bytes(b)
    while b - a > 1:
        m = (a + b) // 2
        if rows_bytes(m) <= budget:
            b = m
        else:
            a = m
    return b


def plan_storage(lz, n, t_end, dt_sample=DT_SAMPLE, budget_bytes=DEFAULT_BUDGET, *, grid=None):
    """Kymograph and frame intervals that keep a run file within ``budget_bytes``.

    The rule is the module docstring's: the slab series at every sample, then
    the kymograph and the frames at their finest intervals if both fit, else
    half of the rest each (what one half leaves unused goes to the other).

    Parameters
    ----------
    lz : float
        Pipe length, a.
    n : int
        Spheres.
    t_end : float
        Run length, a/U0 (samples ``0 .. ceil(t_end / dt_sample)``).
    dt_sample : float
        Sampling interval, a/U0.
    budget_bytes : float
        Largest file, bytes.
    grid : SamplingGrid, optional
        The slabs, bins, rules and finest intervals (``position_every``,
        ``kymograph_every``) to plan from; its ``dt_sample`` must be
        ``dt_sample``. Default: slabs of 4 a, bins of 1 a, compact slabs,
        frames at most every 15 a/U0 (the reproduce runs'), the kymograph at
        most every sample.

    Returns
    -------
    StoragePlan
        ``fits`` is False when even the slab series and the coarsest rows
        exceed the budget; its intervals are then the coarsest (about two
        rows each) and the study refuses such a run.
    """
    lz, t_end, dt_sample = float(lz), float(t_end), float(dt_sample)
    if not (math.isfinite(lz) and lz > 0):
        raise ValueError(f"lz must be a positive length, got {lz!r}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not (math.isfinite(t_end) and t_end >= 0):
        raise ValueError(f"t_end must be a time >= 0, got {t_end!r}")
    if not (math.isfinite(dt_sample) and dt_sample > 0):
        raise ValueError(f"dt_sample must be a positive time, got {dt_sample!r}")
    if not (math.isfinite(budget_bytes) and budget_bytes > 0):
        raise ValueError(f"budget_bytes must be a positive number, got {budget_bytes!r}")
    if grid is None:
        grid = SamplingGrid(dt_sample=dt_sample, n_slabs=max(1, round(lz / 4.0)),
                            n_bins=max(3, round(lz)), compact_slabs=True,
                            position_every=max(dt_sample, round(15.0 / dt_sample) * dt_sample))
    elif abs(grid.dt_sample - dt_sample) > 1e-12 * dt_sample:
        raise ValueError(f"grid.dt_sample = {grid.dt_sample:g} differs from dt_sample = "
                         f"{dt_sample:g}")
    # the finest intervals in samples (sampling_plan checks they are whole)
    plan0 = grid.replace(flush_every=dt_sample).plan(dt_sample)
    k0, p0 = plan0.kymograph_every, plan0.position_every
    ns = n_samples_for(t_end, dt_sample) + 1
    slab_dtype = slab_dtype_for(n, grid.compact_slabs)
    n_wall = 0

    def size(k, p):
        return projected_file_bytes(n, grid.n_slabs, grid.n_bins, ns, k, p, slab_dtype, n_wall)

    # bytes add up part by part (chunks and their index alike), so the kymograph
    # and the frames are priced as increments over the file with one row of each
    base = size(ns, ns)["total"]
    rest = float(budget_bytes) - base
    coarse = max(1, ns - 1)  # two rows: samples 0 and ns - 1

    def kymo_bytes(k):
        return size(k, ns)["total"] - base

    def frame_bytes(p):
        return size(ns, p)["total"] - base

    if kymo_bytes(k0) + frame_bytes(p0) <= rest:
        k, p = k0, p0
    elif frame_bytes(p0) <= rest / 2:
        p = p0
        k = _smallest_interval(k0, kymo_bytes, rest - frame_bytes(p), max(k0, coarse))
    elif kymo_bytes(k0) <= rest / 2:
        k = k0
        p = _smallest_interval(p0, frame_bytes, rest - kymo_bytes(k), max(p0, coarse))
    else:
        k = _smallest_interval(k0, kymo_bytes, rest / 2, max(k0, coarse))
        p = _smallest_interval(p0, frame_bytes, rest - kymo_bytes(k), max(p0, coarse))
    final = size(k, p)
    planned = grid.replace(kymograph_every=None if k == 1 else k * dt_sample,
                           position_every=p * dt_sample, budget_bytes=float(budget_bytes))
    return StoragePlan(
        lz=lz, n=int(n), t_end=t_end, dt_sample=dt_sample, budget_bytes=float(budget_bytes),
        n_samples=ns, n_slabs=grid.n_slabs, n_bins=grid.n_bins, slab_dtype=slab_dtype.name,
        kymograph_every=int(k), position_every=int(p), kymograph_dt=k * dt_sample,
        position_dt=p * dt_sample, samples_bytes=final["samples"],
        kymograph_bytes=final["kymograph"], frames_bytes=final["frames"],
        overhead_bytes=final["overhead"], projected_bytes=final["total"],
        fits=bool(final["total"] <= budget_bytes), grid=planned)
