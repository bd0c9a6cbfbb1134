"""The lock-protected hand-over between a simulation thread and its session.

One writer (the simulation worker, :mod:`app.worker`) and any number of
readers (the session's periodic callback, the render thread) share a
:class:`SnapshotBuffer`:

- the **latest snapshot** (:class:`Snapshot`): an immutable record of the
  simulation at one instant (positions, velocities, time, St', step rate,
  status). Readers only ever see whole snapshots: the writer builds a new
  one from copies and swaps a reference under the lock;
- the **history** of the run: one row per sample (every ``dt_sample`` =
  0.3 a/U0: slab densities, a kymograph row, V-bar, collision count) and
  one particle frame every few samples. The writer appends batches under the
  lock; readers get *copies* of the rows they ask for, so nothing they hold
  changes afterwards.

Every write bumps :attr:`SnapshotBuffer.version` and wakes threads blocked
in :meth:`SnapshotBuffer.wait`. Rows carry their absolute sample index
(sample 0 is t = 0 of the run), so a reader can ask for "everything since
index i" even after the oldest rows were dropped to respect
``max_samples``.

Nothing here touches Bokeh or Panel; the module is plain numpy and
threading, usable and testable without a server.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace

import numpy as np

from granviz.runs.sampling import SamplingGrid

#: The sampling grid whose rows the buffer holds by default (the paper's).
_GRID = SamplingGrid()

__all__ = ["Snapshot", "SnapshotBuffer", "History", "row_limit", "MIN_WIDE_ROWS"]

#: Statuses a snapshot can carry.
STATUSES = ("starting", "running", "paused", "error", "stopped")


@dataclass(frozen=True)
class Snapshot:
    """The simulation at one instant, as published by the worker.

    Attributes
    ----------
    version : int
        Buffer version at publication (increases with every write).
    generation : int
        Run counter: increases with every (re)start of the simulation.
    status : str
        One of ``"starting"``, ``"running"``, ``"paused"``, ``"error"``,
        ``"stopped"``.
    message : str
        Human-readable note (the error, or why the run restarted).
    params : sim.SimParams or None
        Parameters of the run (``st`` is the initial one; see ``st``).
    st : float
        St' in effect now (changed live by the slider).
    time : float
        Simulated time, a/U0.
    step_count : int
    n_collisions : int
    n_event_cap_hits : int
        Steps that reached the simulation's cap on contact events
        (``sim.Simulation.n_event_cap_hits``; 0 normally, shown always).
    positions, velocities : numpy.ndarray, shape (N, 3)
        Copies; units a and U0.
    wall_positions : numpy.ndarray, shape (M, 3)
        Fixed wall spheres (M = 0 without a wall).
    box : numpy.ndarray, shape (3,)
        Cell sides (Lx, Ly, Lz), a.
    steps_per_s : float
        Simulation steps per wall-clock second over the last ~2 s.
    time_per_s : float
        Simulated time per wall-clock second, (a/U0)/s.
    n_samples : int
        Samples taken in this run so far (absolute count, dropped rows
        included); the newest has index ``n_samples - 1``.
    segment_start : int
        Sample index from which St' has had its present value (the start of
        the run or the last St' change): the running spectrum uses only
        samples from here on.
    dt_sample : float
        Sampling interval, a/U0.
    wall_clock : float
        ``time.perf_counter()`` at publication, s.
    """

    version: int = 0
    generation: int = 0
    status: str = "starting"
    message: str = ""
    params: object = None
    st: float = float("nan")
    time: float = 0.0
    step_count: int = 0
    n_collisions: int = 0
    n_event_cap_hits: int = 0
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    wall_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    box: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)
    steps_per_s: float = 0.0
    time_per_s: float = 0.0
    n_samples: int = 0
    segment_start: int = 0
    dt_sample: float = _GRID.dt_sample
    wall_clock: float = 0.0


class _Table:
    """Growable columns of equal length (amortised doubling, oldest dropped).

    ``columns`` maps a name to (row_shape, dtype). Not thread-safe: the
    owning :class:`History` holds the lock.
    """

    def __init__(self, columns, capacity=1024, limit=None):
        self._spec = dict(columns)
        self.limit = limit
        capacity = capacity if limit is None else max(1, min(capacity, limit))
        self._data = {k: np.zeros((capacity,) + tuple(s), dtype=d)
                      for k, (s, d) in self._spec.items()}
        self.n = 0

    def extend(self, rows):
        m = len(next(iter(rows.values())))
        if m == 0:
            return
        cap = len(next(iter(self._data.values())))
        if self.n + m > cap:
            new_cap = max(2 * cap, self.n + m)
            if self.limit is not None:
                # never more than the rows kept: doubling past the limit
                # would hold up to twice the history's memory for good
                new_cap = max(min(new_cap, self.limit), self.n + m)
            for k, a in self._data.items():
                b = np.zeros((new_cap,) + a.shape[1:], dtype=a.dtype)
                b[:self.n] = a[:self.n]
                self._data[k] = b
        for k, a in self._data.items():
            a[self.n:self.n + m] = rows[k]
        self.n += m

    def drop_first(self, k):
        k = min(int(k), self.n)
        if k <= 0:
            return
        for a in self._data.values():
            a[:self.n - k] = a[k:self.n]
        self.n -= k

    def copy(self, lo=0, hi=None, columns=None):
        hi = self.n if hi is None else min(hi, self.n)
        lo = max(0, min(lo, hi))
        names = self._data if columns is None else columns
        return {k: self._data[k][lo:hi].copy() for k in names}

    def column(self, name):
        return self._data[name][:self.n]

    @property
    def nbytes(self):
        """Bytes of the allocated columns (rows held and room to grow)."""
        return sum(a.nbytes for a in self._data.values())


class History:
    """Samples and particle frames of one run (held by :class:`SnapshotBuffer`).

    Sample columns: ``index`` (int64), ``step`` (int64), ``time`` (a/U0),
    ``slab`` (n_slabs,) float32, ``kymo`` (n_bins,) float32, ``v_bar`` (U0),
    ``n_collisions`` (int64). Frame columns: ``index`` (sample index of the
    frame), ``step``, ``time``, ``positions`` (N, 3), ``velocities`` (N, 3).

    float32 halves the memory of the two wide columns; slab counts are small
    integers (exact in float32) and the kymograph's sphere volumes per bin
    need no more than 7 digits.
    """

    def __init__(self, n=0, n_slabs=_GRID.n_slabs, n_bins=_GRID.n_bins, max_samples=None):
        self.n_particles = int(n)
        self.n_slabs = int(n_slabs)
        self.n_bins = int(n_bins)
        self.samples = _Table({
            "index": ((), np.int64), "step": ((), np.int64), "time": ((), np.float64),
            "slab": ((self.n_slabs,), np.float32), "kymo": ((self.n_bins,), np.float32),
            "v_bar": ((), np.float64), "n_collisions": ((), np.int64)}, limit=max_samples)
        self.frames = _Table({
            "index": ((), np.int64), "step": ((), np.int64), "time": ((), np.float64),
            "positions": ((self.n_particles, 3), np.float64),
            "velocities": ((self.n_particles, 3), np.float64)}, capacity=256)
        self.n_dropped = 0


#: Fewest sample rows a history of wide rows keeps (:func:`row_limit`): two
#: spectra of the paper's 16384 samples.
MIN_WIDE_ROWS = 2 * 16384


def _row_bytes(n_slabs, n_bins):
    # index, step, time, v_bar, n_collisions (8 bytes each); slab, kymo (float32)
    return 5 * 8 + 4 * (int(n_slabs) + int(n_bins))


def row_limit(max_samples, n_slabs, n_bins):
    """Sample rows a history of ``n_slabs`` slabs and ``n_bins`` bins keeps.

    ``max_samples`` rows of the paper's grid (20 slabs, 80 bins) take as many
    bytes as the returned number of these rows, but never fewer than
    min(``max_samples``, :data:`MIN_WIDE_ROWS`); rows no wider than the
    paper's keep ``max_samples``. E.g. 2**17 -> 32768 at Lz = 1280 (320
    slabs, 320 bins).
    """
    m = int(max_samples)
    ref, row = _row_bytes(_GRID.n_slabs, _GRID.n_bins), _row_bytes(n_slabs, n_bins)
    if row <= ref:
        return m
    return max(min(m, MIN_WIDE_ROWS), (m * ref) // row)


class SnapshotBuffer:
    """Latest snapshot plus run history, shared by one writer and many readers.

    Parameters
    ----------
    max_samples : int
        Most sample rows kept (default 2**17 = 131072, 39 000 a/U0 at
        0.3 a/U0 per sample; its memory is stated in the README) of the
        paper's grid (20 slabs, 80 bins). A run with wider rows (a longer
        pipe) keeps as many as fit the same bytes, but at least
        :data:`MIN_WIDE_ROWS` (:func:`row_limit`). When full, the oldest
        quarter of the rows (and the frames before the first kept sample)
        is dropped; :attr:`History.n_dropped` counts them.

    Notes
    -----
    All methods are thread-safe. Readers receive copies (or immutable
    snapshots) and never hold the lock while they work.
    """

    def __init__(self, max_samples=2 ** 17):
        if int(max_samples) < 16:
            raise ValueError(f"max_samples must be >= 16, got {max_samples!r}")
        self.max_samples = int(max_samples)
        self._cond = threading.Condition(threading.Lock())
        self._version = 0
        self._snapshot = None
        self._history = History(max_samples=self.max_samples)
        self._generation = 0

    # -- writer side ---------------------------------------------------------

    def reset(self, generation, n, n_slabs=_GRID.n_slabs, n_bins=_GRID.n_bins):
        """Start the history of a new run (drops the old one)."""
        with self._cond:
            self._generation = int(generation)
            self._history = History(n, n_slabs, n_bins,
                                    max_samples=row_limit(self.max_samples, n_slabs, n_bins))
            self._version += 1
            self._cond.notify_all()

    def publish(self, snapshot, samples=None, frames=None):
        """Append sample/frame rows (optional) and make ``snapshot`` the latest.

        Parameters
        ----------
        snapshot : Snapshot
            Its ``version`` is set here.
        samples : dict of arrays, optional
            Columns of :class:`History` sample rows (equal lengths).
        frames : dict of arrays, optional
            Columns of frame rows.

        Returns
        -------
        Snapshot
            The stored snapshot (with its version).
        """
        with self._cond:
            h = self._history
            if samples is not None:
                m = len(samples["index"])
                limit = h.samples.limit
                if h.samples.n + m > limit:
                    # drop before appending, so the table never outgrows
                    # its limit; the rows kept are those of appending first
                    k = h.samples.n + m - (3 * limit) // 4
                    old = min(k, h.samples.n)
                    h.samples.drop_first(old)
                    if k > old:
                        samples = {c: v[k - old:] for c, v in samples.items()}
                    h.n_dropped += k
                h.samples.extend(samples)
                if h.n_dropped and h.samples.n:
                    first = int(h.samples.column("index")[0])
                    nf = int(np.searchsorted(h.frames.column("index"), first))
                    h.frames.drop_first(nf)
            if frames is not None:
                h.frames.extend(frames)
            self._version += 1
            snap = replace(snapshot, version=self._version)
            self._snapshot = snap
            self._cond.notify_all()
            return snap

    # -- reader side ---------------------------------------------------------

    @property
    def version(self):
        """Counter bumped by every write."""
        with self._cond:
            return self._version

    def latest(self):
        """The newest :class:`Snapshot`, or None before the first one."""
        with self._cond:
            return self._snapshot

    def wait(self, version, timeout=None):
        """Block until the buffer's version exceeds ``version`` (or timeout).

        Returns
        -------
        Snapshot or None
            The latest snapshot (None if none was published yet).
        """
        with self._cond:
            self._cond.wait_for(lambda: self._version > version, timeout=timeout)
            return self._snapshot

    def nbytes(self):
        """Bytes the history's arrays take now (allocated, not only filled)."""
        with self._cond:
            return self._history.samples.nbytes + self._history.frames.nbytes

    def counts(self):
        """(n_sample_rows, n_frame_rows, first_sample_index) held now."""
        with self._cond:
            h = self._history
            first = int(h.samples.column("index")[0]) if h.samples.n else 0
            return h.samples.n, h.frames.n, first

    def samples(self, since=None, last=None, upto=None, columns=None):
        """Copies of sample rows.

        Parameters
        ----------
        since : int, optional
            Only rows with absolute index >= ``since``.
        last : int, optional
            At most the ``last`` newest of the selected rows.
        upto : int, optional
            Only rows with absolute index < ``upto``.
        columns : sequence of str, optional
            Only these columns (default all).

        Returns
        -------
        dict
            The sample columns of :class:`History`, each with the same
            number of rows, plus ``"generation"`` and ``"n_dropped"``.
        """
        with self._cond:
            t = self._history.samples
            idx = t.column("index")
            lo = 0 if since is None else int(np.searchsorted(idx, since))
            hi = t.n if upto is None else int(np.searchsorted(idx, upto))
            if last is not None:
                lo = max(lo, hi - int(last))
            out = t.copy(lo, hi, columns)
            out["generation"] = self._generation
            out["n_dropped"] = self._history.n_dropped
            return out

    def frames(self, since=None, last=None):
        """Copies of frame rows (``since``: sample index, ``last``: newest k)."""
        with self._cond:
            t = self._history.frames
            idx = t.column("index")
            lo = 0 if since is None else int(np.searchsorted(idx, since))
            hi = t.n
            if last is not None:
                lo = max(lo, hi - int(last))
            out = t.copy(lo, hi)
            out["generation"] = self._generation
            return out
