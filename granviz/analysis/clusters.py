"""Clusters of touching spheres, their motion, collisions and overlaps.

The paper describes run (a) (St' = 0) as "one sharp cluster ... the
internal motions of particles in the cluster almost freeze", (b) and (c) as
broader clusters, N = 60 as "almost frozen in cluster", and the wall as
enhancing "the horizontal motions and the collisional effects" (Ichiki
1995).  This module turns those words into numbers, each a function of
plain arrays:

- :func:`cluster_labels` / :func:`largest_cluster` -- spheres linked when
  their surface gap is below ``gap`` (default :data:`LINK_GAP` = 0.2 a),
  periodic images included (minimum image in x and z; the monolayer has
  y = 0, so y is ignored);
- :func:`largest_cluster_fraction` -- members of the largest cluster over N;
- :func:`internal_motion` -- rms in-plane velocity of the largest
  cluster's members relative to the cluster's mean velocity, over V-bar
  (0 for a rigidly moving cluster);
- :func:`cluster_lifetime` -- decay time of the largest cluster's pair
  membership autocorrelation (definition in its docstring);
- :func:`horizontal_velocity_variance` -- variance of v_x over spheres;
- :func:`collision_rate` -- collision events per sphere per a/U0 from the
  cumulative count a run file stores;
- :func:`overlap_depths` / :func:`overlap_histogram` -- how far spheres
  interpenetrate (2 a minus the centre distance), for stepping modes that
  allow overlap;
- :func:`density_correlation_length` -- the integral correlation length of
  the density along z (how sharp or broad the clusters are), from a
  kymograph;
- :func:`uniformity_index` -- the slab-count variance across slabs over
  that of independent uniform positions (binomial), the measure of "the
  uniform state is unstable";
- :func:`pattern_persistence` -- how long the density pattern keeps its
  shape while it moves (steady against unsteady waves).

:func:`granviz.runs.measures.measure_run` returns all of them for a run
file (reading files belongs to the runs room, above this one).

Wall spheres (the optional fixed column at x = 0) never belong to a
cluster: they touch each other, so counting them would link every sphere
resting on the wall into one cluster that never moves.

Units are the project's: lengths in a, velocities in U0, times in a/U0.
"""

from __future__ import annotations

import math

import numpy as np

from granviz.checks import finite_array, positive_float

__all__ = ["LINK_GAP", "LIFETIME_LEVEL", "cluster_labels", "largest_cluster",
           "largest_cluster_fraction", "internal_motion", "cluster_lifetime",
           "membership_autocorrelation", "horizontal_velocity_variance", "collision_rate",
           "overlap_depths", "overlap_histogram", "density_correlation_length",
           "uniformity_index", "pattern_persistence", "PERSISTENCE_LEVEL", "PATTERN_SMOOTHING"]

#: Surface gap (a) below which two spheres belong to one cluster (the gap
#: named in the claims: spheres closer than a fifth of a radius).
LINK_GAP = 0.2

#: Level at which the membership autocorrelation has decayed: the lifetime
#: is the lag where it first falls below 1/e.
LIFETIME_LEVEL = math.exp(-1.0)

#: Level of the co-moving profile correlation below which the density
#: pattern counts as changed (:func:`pattern_persistence`).
PERSISTENCE_LEVEL = 0.5

#: Height over which kymographs are smoothed before their pattern is
#: followed, a: the slab height, as for V_c in Table II
#: (:func:`granviz.analysis.spectra.analyze_series`).
PATTERN_SMOOTHING = 4.0


# ---------------------------------------------------------------------------
# input checks

def _box(box):
    try:
        b = np.asarray(box, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"box must be three numbers (Lx, Ly, Lz), got {box!r}") from None
    if b.shape != (3,) or not np.all(np.isfinite(b)) or np.any(b <= 0):
        raise ValueError(f"box must be three positive numbers (Lx, Ly, Lz), got {box!r}")
    return b


def _frames(x, name):
    """``x`` as (T, N, 3) and whether it was one (N, 3) frame."""
    arr = finite_array(x, name, (2, 3), {2: "(N, 3)", 3: "(T, N, 3)"})
    if arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (N, 3) or (T, N, 3), got shape {arr.shape}")
    single = arr.ndim == 2
    return (arr[None] if single else arr), single


def check_gap(gap):
    """``gap`` as a finite float >= 0 (a link gap, a), or a one-line ValueError."""
    g = float(gap) if isinstance(gap, (int, float, np.floating, np.integer)) else math.nan
    if not (math.isfinite(g) and g >= 0):
        raise ValueError(f"gap must be a finite number >= 0, got {gap!r}")
    return g


def _pair_distances(xz, lx, lz):
    """(N, N) minimum-image centre distances of in-plane centres (N, 2)."""
    d = xz[:, None, :] - xz[None, :, :]
    d[..., 0] -= lx * np.round(d[..., 0] / lx)
    d[..., 1] -= lz * np.round(d[..., 1] / lz)
    return np.hypot(d[..., 0], d[..., 1])


# ---------------------------------------------------------------------------
# clusters

def cluster_labels(positions, box, gap=LINK_GAP):
    """Cluster label of every sphere, per frame.

    Two spheres are linked when their surface gap ``r - 2`` is below
    ``gap`` (``r`` the minimum-image centre distance in the x-z plane);
    clusters are the connected components of that graph (a chain across the
    periodic z boundary is one cluster).  Minimum image is enough: a link
    needs ``r < 2 + gap``, and in a cell at least ``2 (2 + gap)`` wide only
    one image of a pair can be that close.

    Parameters
    ----------
    positions : array_like, shape (N, 3) or (T, N, 3)
        Sphere centres, a (y is ignored).
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz), a.
    gap : float
        Link gap, a (>= 0; default :data:`LINK_GAP`).

    Returns
    -------
    numpy.ndarray of int, shape (N,) or (T, N)
        Labels 0, 1, ... numbered by decreasing cluster size (0 is the
        largest; ties by the smallest member index).

    Raises
    ------
    ValueError
        Bad shapes, NaN, a bad box, a negative gap, or a cell too narrow
        for minimum image (Lx or Lz < 2 (2 + gap)).
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    pos, single = _frames(positions, "positions")
    b = _box(box)
    g = check_gap(gap)
    lx, lz = float(b[0]), float(b[2])
    if min(lx, lz) < 2.0 * (2.0 + g):
        raise ValueError(f"box Lx = {lx:g}, Lz = {lz:g} is narrower than 2 (2 + gap) = "
                         f"{2 * (2 + g):g}: minimum image would miss links")
    n = pos.shape[1]
    out = np.empty(pos.shape[:2], dtype=np.int64)
    for t in range(pos.shape[0]):
        r = _pair_distances(pos[t][:, [0, 2]], lx, lz)
        link = r < 2.0 + g
        np.fill_diagonal(link, False)
        _, lab = connected_components(csr_matrix(link), directed=False)
        sizes = np.bincount(lab)
        first = np.full(sizes.size, n)
        np.minimum.at(first, lab, np.arange(n))
        order = np.lexsort((first, -sizes))  # largest first, ties by first member
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        out[t] = rank[lab]
    return out[0] if single else out


def largest_cluster(positions, box, gap=LINK_GAP):
    """Membership mask of the largest cluster, per frame.

    Parameters
    ----------
    positions : array_like, shape (N, 3) or (T, N, 3)
    box : sequence of 3 float
    gap : float

    Returns
    -------
    numpy.ndarray of bool, shape (N,) or (T, N)
        See :func:`cluster_labels` (label 0).
    """
    return cluster_labels(positions, box, gap) == 0


def largest_cluster_fraction(positions, box, gap=LINK_GAP):
    """Members of the largest cluster over N, per frame.

    Parameters
    ----------
    positions : array_like, shape (N, 3) or (T, N, 3)
        Sphere centres, a.
    box : sequence of 3 float
    gap : float
        Link gap, a (:func:`cluster_labels`).

    Returns
    -------
    float or numpy.ndarray, shape (T,)
        In [1/N, 1]: 1/N when no two spheres are linked, 1 for one cluster.
    """
    mask = largest_cluster(positions, box, gap)
    frac = mask.mean(axis=-1)
    return float(frac) if np.ndim(frac) == 0 else frac


def internal_motion(positions, velocities, box, v_bar=None, gap=LINK_GAP):
    """rms velocity of the largest cluster's members relative to its mean, over V-bar.

    For each frame the members i of the largest cluster C give

        m = sqrt( < |v_i - <v>_C|^2 >_C ) / V-bar,

    with in-plane velocities (v_x, v_z).  A rigidly translating cluster
    gives 0; "internal motions ... almost freeze" means m << 1.

    Parameters
    ----------
    positions, velocities : array_like, shape (N, 3) or (T, N, 3)
        Centres (a) and velocities (U0) of the same frames.
    box : sequence of 3 float
    v_bar : float or array_like of shape (T,), optional
        The speed scale V-bar, U0 (> 0).  Default: each frame's mean
        downward speed of all spheres, ``-<v_z>``.
    gap : float
        Link gap, a.

    Returns
    -------
    float or numpy.ndarray, shape (T,)
        Dimensionless; NaN for a frame whose largest cluster is one sphere
        (no internal motion to speak of; a 0 there would read as frozen).

    Raises
    ------
    ValueError
        Mismatched shapes, or a V-bar that is not positive.
    """
    pos, single = _frames(positions, "positions")
    vel, _ = _frames(velocities, "velocities")
    if vel.shape != pos.shape:
        raise ValueError(f"velocities must have the shape of positions {pos.shape}, "
                         f"got {vel.shape}")
    if v_bar is None:
        vb = -vel[:, :, 2].mean(axis=1)
    else:
        vb = np.broadcast_to(np.asarray(v_bar, dtype=float), (pos.shape[0],))
    if not np.all(np.isfinite(vb) & (vb > 0)):
        raise ValueError(f"v_bar must be positive (the mean downward speed), got "
                         f"{np.asarray(vb).min():g}")
    mask = largest_cluster(pos, box, gap)
    out = np.empty(pos.shape[0])
    for t in range(pos.shape[0]):
        v = vel[t][mask[t]][:, [0, 2]]
        if v.shape[0] < 2:
            out[t] = math.nan
            continue
        dv = v - v.mean(axis=0)
        out[t] = math.sqrt(float(np.mean(np.sum(dv * dv, axis=1)))) / float(vb[t])
    return float(out[0]) if single else out


def membership_autocorrelation(labels, max_lag=None):
    """Pair membership autocorrelation of the largest cluster.

    For a lag L (in frames),

        A(L) = < #{pairs (i, j) in the largest cluster at t that share a
                 cluster (any) at t + L} / #{pairs in the largest cluster at t} >_t,

    averaged over the frames t whose largest cluster has at least two
    members.  A(0) = 1; a cluster whose members stay together keeps A = 1;
    one that dissolves decays towards the chance level (about the sum of
    squared cluster fractions).

    Parameters
    ----------
    labels : array_like of int, shape (T, N)
        :func:`cluster_labels` of consecutive, evenly spaced frames.
    max_lag : int, optional
        Largest lag (default T - 1).

    Returns
    -------
    numpy.ndarray, shape (max_lag + 1,)
        A(L) for L = 0 .. max_lag; NaN where no frame qualifies.
    """
    lab = np.asarray(labels)
    if lab.ndim != 2 or lab.shape[0] < 1 or lab.shape[1] < 1:
        raise ValueError(f"labels must have shape (T, N), got shape {lab.shape}")
    if not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels must be integers, got dtype {lab.dtype}")
    t_n = lab.shape[0]
    max_lag = t_n - 1 if max_lag is None else int(max_lag)
    if not 0 <= max_lag < t_n:
        raise ValueError(f"max_lag must lie in [0, {t_n - 1}], got {max_lag}")
    same = lab[:, :, None] == lab[:, None, :]  # (T, N, N)
    base = (lab == 0)[:, :, None] & (lab == 0)[:, None, :]
    iu = np.triu_indices(lab.shape[1], 1)
    base = base[:, iu[0], iu[1]]
    same = same[:, iu[0], iu[1]]
    n_base = base.sum(axis=1)
    ok = n_base > 0
    out = np.full(max_lag + 1, np.nan)
    for lag in range(max_lag + 1):
        t0 = np.flatnonzero(ok[:t_n - lag])
        if t0.size:
            kept = np.sum(base[t0] & same[t0 + lag], axis=1)
            out[lag] = float(np.mean(kept / n_base[t0]))
    return out


def cluster_lifetime(labels, dt_frame, level=LIFETIME_LEVEL, max_lag=None):
    """Lifetime of the largest cluster: decay time of its membership autocorrelation.

    Definition: the lag at which :func:`membership_autocorrelation` first
    falls below ``level`` (default 1/e), interpolated linearly between
    frames, in a/U0.  If it never does within the record, the result is
    ``inf`` and ``lower_bound`` is the longest lag looked at: the cluster
    outlives the record.

    Parameters
    ----------
    labels : array_like of int, shape (T, N)
        :func:`cluster_labels` of frames ``dt_frame`` apart.
    dt_frame : float
        Time between frames, a/U0.
    level : float
        Decay level in (0, 1).
    max_lag : int, optional
        Largest lag in frames (default T // 2, so every lag averages over
        at least half the record).

    Returns
    -------
    dict
        ``lifetime`` (a/U0, or inf), ``lower_bound`` (a/U0: the lifetime,
        or the longest lag when it is inf), ``lags`` (a/U0), ``A``.
    """
    dt_frame = positive_float(dt_frame, "dt_frame")
    if not (isinstance(level, (int, float)) and 0 < level < 1):
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise ValueError(f"labels must have shape (T, N), got shape {lab.shape}")
    if max_lag is None:
        max_lag = max(1, lab.shape[0] // 2) if lab.shape[0] > 1 else 0
    a = membership_autocorrelation(lab, max_lag)
    lags = np.arange(a.size) * dt_frame
    below = np.flatnonzero(a < level)
    if below.size == 0:
        life = math.inf
        lower = float(lags[-1])
    else:
        k = int(below[0])
        if k == 0 or not np.isfinite(a[k - 1]):
            life = float(lags[k])
        else:
            frac = (a[k - 1] - level) / (a[k - 1] - a[k])
            life = float(lags[k - 1] + frac * dt_frame)
        lower = life
    return {"lifetime": life, "lower_bound": lower, "lags": lags, "A": a}


# ---------------------------------------------------------------------------
# motion, collisions, overlaps

def horizontal_velocity_variance(velocities):
    """Variance of the horizontal velocity v_x over the spheres, per frame.

    ``<v_x^2> - <v_x>^2`` over the N spheres of each frame, U0^2.  The mean
    is removed per frame, so a drift of the whole layer does not count.

    Parameters
    ----------
    velocities : array_like, shape (N, 3) or (T, N, 3)
        Velocities, U0.

    Returns
    -------
    float or numpy.ndarray, shape (T,)
    """
    vel, single = _frames(velocities, "velocities")
    out = vel[:, :, 0].var(axis=1)
    return float(out[0]) if single else out


def collision_rate(n_collisions, times, n_spheres, t_start=None):
    """Collision events per sphere per a/U0 from a cumulative count.

    ``(n(t_last) - n(t_start)) / (N (t_last - t_start))``.  Each
    sphere-sphere event involves two spheres, so a sphere takes part in
    twice this many (an event with a wall sphere involves one mobile one).

    Parameters
    ----------
    n_collisions : array_like, shape (T,)
        Collisions since t = 0 at each sample (a run file's
        ``n_collisions``), non-decreasing.
    times : array_like, shape (T,)
        Sample times, a/U0, increasing.
    n_spheres : int
        N, the mobile spheres.
    t_start : float, optional
        Start of the window, a/U0 (default the first sample): the first
        sample at or after it is used.

    Returns
    -------
    float
        Events per sphere per a/U0.
    """
    c = finite_array(n_collisions, "n_collisions", (1,), {1: "(T,)"})
    t = finite_array(times, "times", (1,), {1: "(T,)"})
    if c.shape != t.shape:
        raise ValueError(f"n_collisions {c.shape} and times {t.shape} must have one shape")
    if isinstance(n_spheres, bool) or not isinstance(n_spheres, (int, np.integer)) \
            or n_spheres < 1:
        raise ValueError(f"n_spheres must be a positive integer, got {n_spheres!r}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("times must be increasing")
    if np.any(np.diff(c) < 0):
        raise ValueError("n_collisions must be non-decreasing (a cumulative count)")
    i0 = 0 if t_start is None else int(np.searchsorted(t, float(t_start) - 1e-9))
    if i0 >= t.size - 1:
        raise ValueError(f"t_start = {t_start!r} leaves fewer than 2 samples "
                         f"(last sample at {t[-1]:g})")
    return float((c[-1] - c[i0]) / (int(n_spheres) * (t[-1] - t[i0])))


def overlap_depths(positions, box, wall_positions=None):
    """Depth ``2 - r`` of every overlapping pair (r < 2), all frames together.

    Pairs are the mobile spheres among themselves (minimum image in x and
    z) and, when ``wall_positions`` is given, each mobile sphere with each
    wall sphere.  The exact model keeps depths below ~1e-9; a stepping
    mode that allows overlap shows how deep it goes.

    Parameters
    ----------
    positions : array_like, shape (N, 3) or (T, N, 3)
        Centres, a.
    box : sequence of 3 float
    wall_positions : array_like, shape (M, 3), optional
        Fixed wall spheres, a.

    Returns
    -------
    numpy.ndarray, shape (K,)
        Depths (a) of the K overlapping pair-frames, > 0; empty when no
        pair overlaps.
    """
    pos, _ = _frames(positions, "positions")
    b = _box(box)
    lx, lz = float(b[0]), float(b[2])
    wall = None
    if wall_positions is not None and np.size(wall_positions):
        wall = finite_array(wall_positions, "wall_positions", (2,), {2: "(M, 3)"})
        if wall.shape[1] != 3:
            raise ValueError(f"wall_positions must have shape (M, 3), got {wall.shape}")
    iu = np.triu_indices(pos.shape[1], 1)
    out = []
    for t in range(pos.shape[0]):
        xz = pos[t][:, [0, 2]]
        r = _pair_distances(xz, lx, lz)[iu]
        out.append(2.0 - r[r < 2.0])
        if wall is not None:
            d = xz[:, None, :] - wall[None, :, [0, 2]]
            d[..., 0] -= lx * np.round(d[..., 0] / lx)
            d[..., 1] -= lz * np.round(d[..., 1] / lz)
            rw = np.hypot(d[..., 0], d[..., 1]).ravel()
            out.append(2.0 - rw[rw < 2.0])
    return np.concatenate(out) if out else np.zeros(0)


def overlap_histogram(depths, edges=None):
    """Histogram of overlap depths on log-spaced bins.

    Parameters
    ----------
    depths : array_like, shape (K,)
        :func:`overlap_depths` (a), may be empty.
    edges : array_like, optional
        Bin edges, a (default 1e-12 .. 2 in 14 decades, two bins each).

    Returns
    -------
    dict
        ``max`` (a; 0 without overlap), ``mean`` (a; 0 without overlap),
        ``n`` (pair-frames), ``edges`` (a), ``counts``.
    """
    d = np.asarray(depths, dtype=float).reshape(-1)
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("depths must be finite numbers >= 0")
    e = np.geomspace(1e-12, 2.0, 29) if edges is None else np.asarray(edges, dtype=float)
    if e.ndim != 1 or e.size < 2 or np.any(np.diff(e) <= 0):
        raise ValueError("edges must be an increasing 1-d array of at least 2 values")
    counts, _ = np.histogram(d, bins=e)
    return {"max": float(d.max()) if d.size else 0.0,
            "mean": float(d.mean()) if d.size else 0.0, "n": int(d.size),
            "edges": e.tolist(), "counts": counts.tolist()}


# ---------------------------------------------------------------------------
# density pattern

def density_correlation_length(kymo, bin_height):
    """Integral correlation length of the density along z, a.

    Each kymograph row has its mean removed; the periodic autocorrelation
    along z, ``C(s) = < sum_z drho(t, z) drho(t, z + s) >_t``, is computed
    by FFT and normalised by C(0).  The result is its integral from 0 to
    its first zero, ``xi = int_0^s0 C(s) ds`` (trapezoidal between bins,
    the zero interpolated linearly; up to Lz/2 if C stays positive).  For
    a top hat of width w in a period Lz the autocorrelation is a triangle
    and ``xi = w (Lz - w) / (2 Lz)``.  The integral, unlike the half width,
    is not dominated by the single-sphere peak of C at s < 2 a: a broad
    cluster adds a long positive tail.  A uniform state of hard spheres
    gives about a sphere radius (the volume-rule kymograph spreads each
    sphere over 2 a, and hard cores make C negative beyond).

    Parameters
    ----------
    kymo : array_like, shape (T, n_bins)
        Density along z against time (a run file's ``kymograph``).
    bin_height : float
        Height of one bin, a.

    Returns
    -------
    float
        a; NaN when every row is constant.
    """
    kk = finite_array(kymo, "kymo", (2,))
    h = positive_float(bin_height, "bin_height")
    if kk.shape[1] < 4:
        raise ValueError(f"kymo needs at least 4 bins along z, got {kk.shape[1]}")
    d = kk - kk.mean(axis=1, keepdims=True)
    f = np.fft.rfft(d, axis=1)
    c = np.fft.irfft(np.mean(np.abs(f) ** 2, axis=0), n=kk.shape[1])
    if not c[0] > 0:
        return math.nan
    half = c[: kk.shape[1] // 2 + 1] / c[0]
    below = np.flatnonzero(half <= 0.0)
    if below.size == 0:
        return float(h * (np.sum(half) - 0.5 * (half[0] + half[-1])))
    k = int(below[0])
    area = np.sum(half[:k]) - 0.5 * (half[0] + half[k - 1])  # trapezoids up to bin k - 1
    x = half[k - 1] / (half[k - 1] - half[k])  # the zero, as a fraction of the last bin
    return float(h * (area + 0.5 * half[k - 1] * x))


def uniformity_index(slab_counts, n_spheres):
    """Slab-count variance across slabs over that of independent uniform centres.

    For each sample the variance of the centre counts across the n slabs is
    divided by the binomial variance ``N p (1 - p)``, p = 1/n, that N
    independent uniform centres would give; the mean over samples is
    returned.  About 1 for a uniform state (hard cores make it a little
    smaller), well above 1 once clusters form.

    Parameters
    ----------
    slab_counts : array_like, shape (T, n_slabs)
        Centre counts per slab (a run file's ``slab_density`` with the
        count rule).
    n_spheres : int

    Returns
    -------
    float
    """
    s = finite_array(slab_counts, "slab_counts", (2,))
    if isinstance(n_spheres, bool) or not isinstance(n_spheres, (int, np.integer)) \
            or n_spheres < 1:
        raise ValueError(f"n_spheres must be a positive integer, got {n_spheres!r}")
    m = s.shape[1]
    if m < 2:
        raise ValueError(f"slab_counts needs at least 2 slabs, got {m}")
    p = 1.0 / m
    return float(np.mean(s.var(axis=1)) / (n_spheres * p * (1.0 - p)))


def pattern_persistence(kymo, bin_height, dt_sample, level=PERSISTENCE_LEVEL,
                        smoothing=PATTERN_SMOOTHING, max_lag=None):
    """Time over which the moving density pattern keeps its shape, a/U0.

    The kymograph is smoothed over ``smoothing`` (as for V_c) and followed
    by :func:`granviz.analysis.density.cluster_speed_detail`: at each lag of
    its geometric grid the peak of the normalised cross-correlation of
    profiles ``t`` and ``t + lag`` (the pattern shifted by its own motion).
    The persistence is the lag at which that peak first falls below
    ``level`` (linear interpolation between grid lags); ``inf`` when it
    stays above up to ``max_lag``.  A steady wave keeps a peak near 1; an
    unsteady one loses it within a few return times.

    Parameters
    ----------
    kymo : array_like, shape (T, n_bins)
        Density along z against time.
    bin_height : float
        Bin height, a.
    dt_sample : float
        Time between rows, a/U0.
    level : float
        Correlation level in (0, 1).
    smoothing : float
        Smoothing height, a.
    max_lag : int, optional
        Largest lag in rows (default T // 2).

    Returns
    -------
    float
        a/U0, or inf; NaN for a constant kymograph.
    """
    from granviz.analysis.density import cluster_speed_detail, smooth_kymograph

    kk = finite_array(kymo, "kymo", (2,))
    h = positive_float(bin_height, "bin_height")
    dt = positive_float(dt_sample, "dt_sample")
    if not (isinstance(level, (int, float)) and 0 < level < 1):
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    if kk.shape[0] < 3:
        raise ValueError(f"kymo needs at least 3 rows, got {kk.shape[0]}")
    max_lag = max(1, kk.shape[0] // 2) if max_lag is None else max_lag
    det = cluster_speed_detail(smooth_kymograph(kk, h, smoothing), h, dt, max_lag=max_lag,
                               n_lags=48, min_corr=0.0)
    lags = np.asarray(det["all_lags"], dtype=float)
    c = np.asarray(det["all_peak_corr"], dtype=float)
    if c.size == 0:
        return math.nan
    below = np.flatnonzero(c < level)
    if below.size == 0:
        return math.inf
    k = int(below[0])
    if k == 0:
        # already changed at the first lag: interpolate from C(0) = 1
        return float(lags[0] * (1.0 - level) / (1.0 - c[0]) * dt)
    frac = (c[k - 1] - level) / (c[k - 1] - c[k])
    return float((lags[k - 1] + frac * (lags[k] - lags[k - 1])) * dt)
