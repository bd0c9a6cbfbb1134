"""Density waves along the pipe: slab densities, kymographs and their speeds.

Section 3 of Ichiki (1995) describes the density waves by three numbers and
two pictures; this module computes the parts that live in real space:

- :func:`slab_density` -- the density of each of ``n_slabs`` horizontal slabs
  cut across z (the paper's 20 "sub cells" of height 4 a), per frame;
- :func:`kymograph` -- the same on a finer grid, as an image of density along
  z against time;
- :func:`mean_settling_speed` -- V-bar, the mean downward particle speed;
- :func:`cluster_speed` -- V_c, the downward speed of the density pattern,
  from the cross-correlation of kymograph rows;
- :func:`dominant_mode` -- the pattern's strongest spatial Fourier mode along
  the periodic pipe (m plugs evenly spaced give m), and its spacing.

Everything is plain numpy; nothing here depends on :mod:`sim`.  Units follow
the project: lengths in sphere radii a, velocities in U0, times in a/U0.
Gravity points along -z, so "down" speeds are reported positive.

Two density rules are offered, and each function says which is its default:

``"count"``
    the number of sphere centres in a slab.  This is what the paper's "time
    series of density in each sub cell" most plausibly means (a sub-cell
    density of particles), and it is the default of :func:`slab_density`.
``"volume"``
    the sphere volume inside a slab, in units of one sphere volume, by the
    exact spherical-cap integral with periodic wrap.  Each sphere contributes
    exactly 1 summed over all slabs.  It is smooth in the centre heights,
    which makes pictures and correlations on a grid finer than the sphere
    diameter much less noisy; it is the default of :func:`kymograph`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from granviz.checks import finite_array, positive_float, positive_int

__all__ = [
    "slab_density",
    "kymograph",
    "mean_settling_speed",
    "cluster_speed",
    "cluster_speed_detail",
    "cap_fraction_below",
    "dominant_mode",
]

RULES = ("count", "volume")


# ---------------------------------------------------------------------------
# input checks shared by the public functions
# ---------------------------------------------------------------------------

def _check_rule(rule, name="rule"):
    if rule not in RULES:
        raise ValueError(f"{name} must be one of {RULES}, got {rule!r}")
    return rule


# ---------------------------------------------------------------------------
# slab densities
# ---------------------------------------------------------------------------

def cap_fraction_below(u):
    """Fraction of a unit sphere's volume lying below height ``u``.

    For a sphere of radius 1 centred at 0, the volume below the plane at
    height ``u`` is the spherical-cap integral
    ``pi * int_{-1}^{u} (1 - s^2) ds = pi (u - u^3/3 + 2/3)``; divided by the
    sphere volume ``4 pi / 3`` this is

        F(u) = (u + 1)^2 (2 - u) / 4,   -1 <= u <= 1,

    with F = 0 below -1 and F = 1 above 1 (exactly, in floating point, so a
    telescoping sum over slabs gives exactly 1 up to rounding).

    Parameters
    ----------
    u : array_like
        Height above the sphere centre, in sphere radii.

    Returns
    -------
    numpy.ndarray
        F(u), same shape as ``u``.
    """
    u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
    return 0.25 * (u + 1.0) ** 2 * (2.0 - u)


def slab_density(z, lz, n_slabs=20, rule="count", radius=1.0):
    """Density of each horizontal slab of the periodic cell, per frame.

    The period ``[0, lz)`` is cut into ``n_slabs`` slabs of height
    ``h = lz / n_slabs`` (the paper's 20 sub cells of height 4 in a cell of
    height 80; Ichiki 1995, sec. 3).  Heights are wrapped into ``[0, lz)``.

    Parameters
    ----------
    z : array_like, shape (N,) or (T, N)
        Sphere-centre heights (any real values), in a.  A 2-D array is one row
        per frame.
    lz : float
        Period of the cell along z, in a.
    n_slabs : int, optional
        Number of slabs (default 20).
    rule : {"count", "volume"}, optional
        ``"count"`` (default): number of sphere centres in each slab, the
        paper's sub-cell density of particles.  A centre exactly on an edge
        belongs to the slab above it.
        ``"volume"``: sphere volume inside each slab in units of one sphere
        volume, by the exact cap integral :func:`cap_fraction_below` with
        periodic wrap; each sphere contributes exactly 1 summed over slabs.
    radius : float, optional
        Sphere radius for the ``"volume"`` rule, in a (default 1).

    Returns
    -------
    numpy.ndarray, shape (n_slabs,) or (T, n_slabs)
        Slab densities; with either rule each frame sums to N (to rounding
        for ``"volume"``).

    Raises
    ------
    ValueError
        If ``z`` is not 1-D or 2-D or has NaNs, ``lz``, ``n_slabs`` or
        ``radius`` are not positive, or ``rule`` is unknown.
    """
    zz = finite_array(z, "z", (1, 2))
    lz = positive_float(lz, "lz")
    n_slabs = positive_int(n_slabs, "n_slabs")
    _check_rule(rule)
    radius = positive_float(radius, "radius")

    single = zz.ndim == 1
    if single:
        zz = zz[None, :]
    n_frames, n_part = zz.shape
    h = lz / n_slabs
    zw = np.mod(zz, lz)
    # frame offsets let one bincount fill the whole (T, n_slabs) table
    offset = (np.arange(n_frames) * n_slabs)[:, None]

    if rule == "count":
        idx = np.floor(zw / h).astype(np.int64)
        # np.mod can return lz itself for tiny negative inputs
        idx = np.clip(idx, 0, n_slabs - 1)
        out = np.bincount((idx + offset).ravel(),
                          minlength=n_frames * n_slabs).astype(float)
    else:
        out = _volume_slabs(zw, h, n_slabs, radius, offset, n_frames)

    out = out.reshape(n_frames, n_slabs)
    return out[0] if single else out


def _volume_slabs(zw, h, n_slabs, radius, offset, n_frames):
    """Cap-integral slab volumes of wrapped centres ``zw`` (T, N), flattened.

    Slab indices are taken unwrapped (from the sphere's lowest slab upward)
    and folded modulo ``n_slabs`` when accumulated, which is the periodic
    wrap: the parts of a sphere poking out below 0 or above lz land in the
    slabs at the other end. ``offset`` is implied (row t fills slots
    ``t * n_slabs ...``); the loop runs in :func:`_volume_slabs_kernel`.
    """
    # slabs touched: at most floor(2 r / h) + 2; extra offsets add exact zeros
    n_touch = int(math.floor(2.0 * radius / h)) + 2
    return _volume_slabs_kernel(np.ascontiguousarray(zw, dtype=float), float(h),
                                int(n_slabs), float(radius), n_touch)


@njit(cache=True, nogil=True)
def _volume_slabs_kernel(zw, h, n_slabs, radius, n_touch):
    """Loop form of the cap-integral slab volumes (same arithmetic, same order).

    For each touched-slab offset j, every sphere adds F(u_hi) - F(u_lo) of
    :func:`cap_fraction_below` to slab ``(k_lo + j) mod n_slabs`` of its
    frame, summed per pass and then added to the total, exactly as a
    ``numpy.bincount`` per pass would (bitwise equal to the vectorised
    numpy form; tested). Numba, because the dashboard's simulation thread
    computes these rows for every sample (measured: 2.5 times faster than
    the numpy form on 700 frames of 30 spheres in 80 bins).
    """
    n_frames, n_part = zw.shape
    out = np.zeros(n_frames * n_slabs)
    tmp = np.empty(n_slabs)
    # frames are independent: pass by pass within a frame is the same order
    # of additions per slab as pass by pass over the whole table
    for t in range(n_frames):
        base = t * n_slabs
        for j in range(n_touch):
            tmp[:] = 0.0
            for i in range(n_part):
                z = zw[t, i]
                k = np.int64(math.floor((z - radius) / h)) + j
                u_lo = min(1.0, max(-1.0, (k * h - z) / radius))
                u_hi = min(1.0, max(-1.0, ((k + 1) * h - z) / radius))
                f_lo = 0.25 * (u_lo + 1.0) ** 2 * (2.0 - u_lo)
                f_hi = 0.25 * (u_hi + 1.0) ** 2 * (2.0 - u_hi)
                tmp[k % n_slabs] += f_hi - f_lo
            for m in range(n_slabs):
                out[base + m] += tmp[m]
    return out


def kymograph(z, lz, n_bins=80, rule="volume", radius=1.0):
    """Density along z against time: the paper's space-time diagram.

    Parameters
    ----------
    z : array_like, shape (T, N)
        Sphere-centre heights per frame, in a (wrapped into ``[0, lz)``).
    lz : float
        Period along z, in a.
    n_bins : int, optional
        Number of bins along z (default 80, one per sphere radius in the
        default 80-a cell).
    rule : {"volume", "count"}, optional
        As in :func:`slab_density`; the default here is ``"volume"`` because
        bins (1 a) are finer than a sphere (2 a): counting centres would give
        a speckled picture and noisier correlations.

    Returns
    -------
    numpy.ndarray, shape (T, n_bins)
        Row ``t`` is the density profile of frame ``t``; bin ``k`` spans
        ``[k, k + 1) * lz / n_bins``.  Rows sum to N.
    """
    zz = finite_array(z, "z", (2,))
    return slab_density(zz, lz, n_slabs=n_bins, rule=rule, radius=radius)


# ---------------------------------------------------------------------------
# speeds
# ---------------------------------------------------------------------------

def mean_settling_speed(v):
    """V-bar: the mean downward particle speed, ``-<v_z>``.

    Parameters
    ----------
    v : array_like, shape (T, N, 3) or (T, N)
        Particle velocities (all three components, z last) or their z
        components only, in U0.  The average runs over every frame and
        particle given; choose the frames (e.g. the steady part) beforehand.

    Returns
    -------
    float
        V-bar in U0, positive for falling spheres.
    """
    vv = finite_array(v, "v", (2, 3))
    if vv.ndim == 3:
        if vv.shape[2] != 3:
            raise ValueError(f"v must have shape (T, N, 3) or (T, N), got shape {vv.shape}")
        vv = vv[..., 2]
    return float(-np.mean(vv))


def _parabolic_peak(y_minus, y_0, y_plus):
    """Sub-sample offset in (-0.5, 0.5) of the vertex of a parabola through
    three equally spaced samples (standard three-point peak interpolation)."""
    denom = y_minus - 2.0 * y_0 + y_plus
    if denom >= 0.0:  # flat or not a maximum: keep the sample
        return 0.0
    return float(np.clip(0.5 * (y_minus - y_plus) / denom, -0.5, 0.5))


def cluster_speed_detail(kymo, dz, dt_sample, max_lag=None, n_lags=32, min_corr=0.3):
    """V_c with the lags, displacements and correlation peaks behind it.

    Method.  Each kymograph row has its mean removed; for a lag ``L`` (in
    samples) the circular cross-correlation along z of the rows at ``t + L``
    and ``t``,

        C_L(s) = < sum_z drho(t + L, z) drho(t, z + s) >_t / C_0(0),

    is computed by FFT along z and averaged over all available ``t``.  A
    pattern moving down at speed V satisfies ``rho(t + L, z) = rho(t, z + V L
    dt)``, so ``C_L`` peaks at ``s = V L dt``.  The peak is located to a
    fraction of a bin by three-point parabolic interpolation.  Lags run on a
    geometric grid from 1 to ``max_lag``; the peak is searched within +-Lz/4
    of the displacement predicted by the slope fitted so far (0 at the first
    lag, so the pattern must move less than Lz/4 per sample; ties go to the
    shift nearest the prediction), and displacements are unwrapped across
    the period (a pattern that has moved by more than Lz keeps counting).  The grid stops at the
    first lag whose peak correlation falls below ``min_corr`` (the pattern
    has changed too much to be followed).  V_c is the least-squares slope
    through the origin of displacement against lag time,
    ``V_c = sum(d_L L) / (dt sum(L^2))``, which gives most weight to the long
    lags, where a sub-bin error matters least.

    Parameters
    ----------
    kymo : array_like, shape (T, n_bins)
        Density along z (periodic) against time, e.g. from :func:`kymograph`.
    dz : float
        Bin width along z, in a (``lz / n_bins``).
    dt_sample : float
        Time between rows, in a/U0.
    max_lag : int, optional
        Largest lag in samples (default ``T // 4``); at least 1, below T.
    n_lags : int, optional
        Number of lags on the geometric grid (default 32).
    min_corr : float, optional
        Lowest normalised peak correlation a lag may have to be used
        (default 0.3).

    Returns
    -------
    dict
        ``"speed"``: V_c in U0 (positive down, NaN if no lag qualifies, e.g.
        for a uniform state); ``"lags"``: lags used (samples);
        ``"displacement"``: unwrapped downward displacements (a) at those
        lags; ``"peak_corr"``: normalised correlation peaks;
        ``"all_lags"``/``"all_peak_corr"``: every lag tried.
    """
    kk = finite_array(kymo, "kymo", (2,))
    dz = positive_float(dz, "dz")
    dt_sample = positive_float(dt_sample, "dt_sample")
    n_frames, n_bins = kk.shape
    if n_frames < 2:
        raise ValueError(f"kymo needs at least 2 frames (rows), got {n_frames}")
    if n_bins < 3:
        raise ValueError(f"kymo needs at least 3 bins along z (columns), got {n_bins}")
    if max_lag is None:
        max_lag = max(1, n_frames // 4)
    max_lag = positive_int(max_lag, "max_lag")
    if max_lag >= n_frames:
        raise ValueError(f"max_lag must be below the number of frames {n_frames}, got {max_lag}")
    n_lags = positive_int(n_lags, "n_lags")
    if not (0.0 <= float(min_corr) < 1.0):
        raise ValueError(f"min_corr must lie in [0, 1), got {min_corr!r}")

    lz = dz * n_bins
    drho = kk - kk.mean(axis=1, keepdims=True)
    spec = np.fft.rfft(drho, axis=1)
    norm = float(np.mean(np.sum(drho * drho, axis=1)))
    empty = {"speed": float("nan"), "lags": np.zeros(0, int),
             "displacement": np.zeros(0), "peak_corr": np.zeros(0),
             "all_lags": np.zeros(0, int), "all_peak_corr": np.zeros(0)}
    if norm <= 0.0:
        return empty  # a perfectly uniform state has no pattern to follow

    lags = np.unique(np.round(np.geomspace(1, max_lag, n_lags)).astype(int))
    # search offsets ordered by distance from the prediction, so that among
    # equal peaks (a static periodic lattice) the nearest one wins
    half = n_bins // 4
    offsets = np.zeros(2 * half + 1, dtype=np.int64)
    offsets[1::2] = -np.arange(1, half + 1)
    offsets[2::2] = np.arange(1, half + 1)
    used_l, used_d, used_c, tried_c = [], [], [], []
    for lag in lags:
        cross = np.mean(np.conj(spec[lag:]) * spec[:-lag], axis=0)
        corr = np.fft.irfft(cross, n=n_bins) / norm
        pred = (np.dot(used_d, used_l) / np.dot(used_l, used_l) * lag) if used_l else 0.0
        window = (int(np.round(pred / dz)) + offsets) % n_bins
        vals = corr[window]
        k_best = int(window[np.argmax(vals >= vals.max() - 1e-12)])
        peak = float(corr[k_best])
        tried_c.append(peak)
        if peak < min_corr:
            break
        off = _parabolic_peak(corr[(k_best - 1) % n_bins], peak,
                              corr[(k_best + 1) % n_bins])
        shift = (k_best + off) * dz
        # unwrap: the image of the shift nearest the prediction
        shift = shift + lz * np.round((pred - shift) / lz)
        used_l.append(float(lag))
        used_d.append(float(shift))
        used_c.append(peak)

    result = dict(empty)
    result["all_lags"] = lags[:len(tried_c)]
    result["all_peak_corr"] = np.asarray(tried_c)
    if not used_l:
        return result
    ll = np.asarray(used_l)
    dd = np.asarray(used_d)
    result.update(speed=float(np.dot(dd, ll) / (dt_sample * np.dot(ll, ll))),
                  lags=ll.astype(int), displacement=dd,
                  peak_corr=np.asarray(used_c))
    return result


def cluster_speed(kymo, dz, dt_sample, max_lag=None, **kwargs):
    """V_c: the downward speed of the density pattern, from a kymograph.

    See :func:`cluster_speed_detail` for the method (averaged circular
    cross-correlation of profiles at ``t`` and ``t + lag``, parabolic
    sub-bin peak, unwrapped displacements over a geometric grid of lags,
    slope through the origin).

    Parameters
    ----------
    kymo : array_like, shape (T, n_bins)
        Density along z (periodic) against time.
    dz : float
        Bin width along z, in a.
    dt_sample : float
        Time between rows, in a/U0.
    max_lag : int, optional
        Largest lag in samples (default ``T // 4``).
    **kwargs
        ``n_lags``, ``min_corr`` as in :func:`cluster_speed_detail`.

    Returns
    -------
    float
        V_c in U0 (= a / (a/U0)); positive for a pattern moving down,
        negative for one moving up, NaN when there is no pattern to follow.
    """
    return cluster_speed_detail(kymo, dz, dt_sample, max_lag=max_lag, **kwargs)["speed"]


def smooth_kymograph(kymo, dz, vc_bin):
    """The kymograph as V_c sees it: a periodic moving sum over ``vc_bin`` along z.

    Applied by :func:`granviz.analysis.spectra.analyze_series` before measuring V_c: ``width = max(1, round(vc_bin / dz))`` neighbouring
    bins are summed (periodic along z), which keeps the fine grid so the
    correlation peak is still located to a fraction of a bin.  With
    ``width == 1`` the input is returned unchanged.

    Parameters
    ----------
    kymo : ndarray, shape (T, n_bins)
        Density along z against time.
    dz : float
        Bin width, a.
    vc_bin : float
        Smoothing height, a (> 0).

    Returns
    -------
    ndarray, shape (T, n_bins)
    """
    try:
        h = float(vc_bin)
    except (TypeError, ValueError):
        h = math.nan
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"vc_bin must be a positive height in a, got {vc_bin!r}")
    width = max(1, int(round(h / float(dz))))
    if width == 1:
        return kymo
    out = np.zeros_like(kymo, dtype=float)
    for k in range(width):
        out += np.roll(kymo, k - width // 2, axis=1)
    return out


def dominant_mode(kymo, dz, height=4.0):
    """The strongest spatial Fourier mode of a kymograph along the periodic z.

    Each row, smoothed over ``height`` (:func:`smooth_kymograph`) and with its
    mean removed, is Fourier transformed along z; the power of mode m (m
    wavelengths in the cell, Lz = n_bins dz) is averaged over rows and m* is
    the mode m >= 1 of the largest mean power.  A pattern of m evenly spaced
    plugs drifting at V_c gives m* = m (uneven plugs: the spacing that
    dominates, e.g. two plugs 100 a apart in 400 a give 4).  A pattern
    that drifts unchanged passes a fixed slab with the same spectrum in
    time at f = m V_c / Lz, so m* V_c / Lz is the strongest tooth of the
    slab spectrum's comb; its spacing Lz / m* is a division of the period
    where m* stays fixed as Lz grows and an intrinsic distance where Lz / m*
    does.

    Parameters
    ----------
    kymo : array_like, shape (T, n_bins)
        Density along z (periodic) against time, T >= 1, n_bins >= 4.
    dz : float
        Bin width, a (> 0).
    height : float
        Smoothing height, a (> 0): the single spheres' grain is left out.

    Returns
    -------
    m : int
        The strongest mode, 1 <= m <= n_bins // 2.
    spacing : float
        Lz / m, a.
    share : float
        Its share of the mean power of all modes m >= 1 (1 for a pure
        sinusoid).

    Raises
    ------
    ValueError
        A kymograph of the wrong shape, non-finite values, or a pattern with
        no density variation along z.
    """
    k = np.asarray(kymo, dtype=float)
    if k.ndim != 2 or k.shape[0] < 1 or k.shape[1] < 4:
        raise ValueError(f"kymo must be (T, n_bins) with n_bins >= 4, got shape {k.shape}")
    if not np.all(np.isfinite(k)):
        raise ValueError("kymo has non-finite values")
    step = positive_float(dz, "dz")
    sm = smooth_kymograph(k, step, height)
    sm = sm - sm.mean(axis=1, keepdims=True)
    power = np.mean(np.abs(np.fft.rfft(sm, axis=1)[:, 1:k.shape[1] // 2 + 1]) ** 2, axis=0)
    total = float(power.sum())
    if not total > 0.0:
        raise ValueError("kymo has no density variation along z")
    m = int(np.argmax(power)) + 1
    return m, k.shape[1] * step / m, float(power[m - 1] / total)
