"""The low-frequency knee of a spectrum: a broken power-law fit.

Model.  Below the 1/f^alpha range of the slab spectrum the power stops
growing as f falls (Ichiki 1995, sec. 4: "the low-frequency end ... may be
due to the limit of system size or the periodicity").  The knee is where
the two regimes meet, fitted as a continuous broken power law in log-log
coordinates,

    log10 S(f) = c + a_lo * min(x, 0) + a_hi * max(x, 0),   x = log10(f / f_k),

with four parameters: the knee ``f_k``, the level ``c`` at the knee and
the slopes ``a_lo`` (below) and ``a_hi`` (above).  For a fixed ``f_k`` the
model is linear in (c, a_lo, a_hi), so the fit profiles ``log10 f_k``:
ordinary least squares for the other three on a grid of knees, then a
bounded scalar minimisation (Brent) of the residual around the best grid
point.  As in :func:`granviz.analysis.spectra.fit_alpha` the spectrum is
first averaged in log-spaced bins (one point per bin: mean of log10 f and
of log10 S), so each decade weighs the same and the many high-frequency
periodogram values do not swamp the few low-frequency ones.  The knee is
kept at least ``min_side`` bins inside either end of the fitted range.

Error bars.  A single periodogram's regression error is not a statistical
error (neighbouring bins are correlated through the window), so the error
of a knee comes from independent records: :func:`knee_over_records` fits
each record (one per seed) and gives the mean and standard error of
log10 f_k over them.

:func:`knee_scaling` fits log10 f_k against log10 Lz (weighted least
squares) and :func:`knee_verdict` decides between a knee that moves as
1/Lz (slope -1: the periodic cell sets it) and one that settles at an
Lz-independent value (slope 0 over the longest pipes: an intrinsic length).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "VERDICTS",
    "KneeFit",
    "broken_power_law",
    "fit_knee",
    "knee_over_records",
    "knee_scaling",
    "knee_verdict",
]

#: Smallest error of log10 f_k used as a weight (dex).
MIN_ERR = 1e-3

#: The possible answers of :func:`knee_verdict`.
VERDICTS = ("periodicity", "intrinsic", "undecided")


def broken_power_law(f, f_k, level, a_lo, a_hi):
    """S(f) of the continuous broken power law (module docstring).

    Parameters
    ----------
    f : array_like
        Frequencies (> 0), any unit.
    f_k : float
        Knee, same unit as ``f``.
    level : float
        S at the knee.
    a_lo, a_hi : float
        Log-log slopes below and above the knee.

    Returns
    -------
    numpy.ndarray
        S at ``f``, shape of ``f``.
    """
    x = np.log10(np.asarray(f, dtype=float) / float(f_k))
    return float(level) * 10.0 ** (a_lo * np.minimum(x, 0.0) + a_hi * np.maximum(x, 0.0))


class KneeFit(dict):
    """Result of :func:`fit_knee` (a dict with attribute access).

    Keys: ``f_k`` (knee, unit of f), ``log10_f_k``, ``level`` (S at the
    knee), ``a_lo``, ``a_hi`` (slopes), ``rms`` (rms residual in log10 S),
    ``n_bins`` (populated bins fitted), ``f_lo``, ``f_hi`` (fitted range),
    ``at_edge`` (the best knee sits on the limit of its search range: then
    the data show no knee inside the range), ``log_f``, ``log_S`` (the
    binned points).
    """

    def __getattr__(self, key):
        try:
            return self[key]
        except KeyError:
            raise AttributeError(key) from None


def _binned(f, S, f_lo, f_hi, n_bins):
    edges = np.logspace(math.log10(f_lo), math.log10(f_hi), n_bins + 1)
    lf, lS = [], []
    idx = np.digitize(f, edges) - 1
    idx[f == edges[-1]] = n_bins - 1
    for b in range(n_bins):
        m = idx == b
        if np.any(m):
            lf.append(np.mean(np.log10(f[m])))
            lS.append(np.mean(np.log10(S[m])))
    return np.array(lf), np.array(lS)


def _profile(lf, lS, lk):
    x = lf - lk
    A = np.column_stack([np.ones_like(x), np.minimum(x, 0.0), np.maximum(x, 0.0)])
    coef, *_ = np.linalg.lstsq(A, lS, rcond=None)
    r = lS - A @ coef
    return float(r @ r), coef


def fit_knee(f, S, f_lo=None, f_hi=None, n_bins=24, min_side=3):
    """Fit the broken power law to a spectrum; the knee and both slopes.

    Parameters
    ----------
    f : array_like, shape (n_f,)
        Positive frequencies (any unit, e.g. f/f0).
    S : array_like, shape (n_f,)
        Spectrum at ``f`` (> 0 in the range).
    f_lo, f_hi : float, optional
        Fitted range, unit of ``f`` (default: all of ``f``).
    n_bins : int
        Log-spaced bins over the range (>= 2 min_side + 2).
    min_side : int
        Populated bins kept on either side of the knee (>= 2: a slope
        needs two points).

    Returns
    -------
    KneeFit

    Raises
    ------
    ValueError
        Mismatched, non-finite or non-positive input, an empty range, or
        too few populated bins for ``min_side`` on each side.
    """
    ff = np.asarray(f, dtype=float)
    SS = np.asarray(S, dtype=float)
    if ff.ndim != 1 or ff.shape != SS.shape:
        raise ValueError(f"f and S must be 1-D of one shape, got {ff.shape} and {SS.shape}")
    if not (np.all(np.isfinite(ff)) and np.all(np.isfinite(SS))):
        raise ValueError("f and S must be finite")
    f_lo = float(ff.min()) if f_lo is None else float(f_lo)
    f_hi = float(ff.max()) if f_hi is None else float(f_hi)
    if not (0 < f_lo < f_hi):
        raise ValueError(f"the range must satisfy 0 < f_lo < f_hi, got {f_lo:g} .. {f_hi:g}")
    min_side = int(min_side)
    if min_side < 2:
        raise ValueError(f"min_side must be >= 2, got {min_side}")
    if int(n_bins) < 2 * min_side + 2:
        raise ValueError(f"n_bins must be >= 2 min_side + 2 = {2 * min_side + 2}, got {n_bins}")
    inside = (ff >= f_lo) & (ff <= f_hi)
    if np.any(SS[inside] <= 0) or np.any(ff[inside] <= 0):
        raise ValueError("f and S must be positive in the fitted range")
    lf, lS = _binned(ff[inside], SS[inside], f_lo, f_hi, int(n_bins))
    if lf.size < 2 * min_side + 1:
        raise ValueError(f"the range {f_lo:g} .. {f_hi:g} holds {lf.size} populated bins; "
                         f"at least {2 * min_side + 1} are needed")
    # the knee stays between the min_side-th point from either end
    lo, hi = lf[min_side - 1], lf[-min_side]
    grid = np.linspace(lo, hi, 200)
    rss = np.array([_profile(lf, lS, g)[0] for g in grid])
    j = int(np.argmin(rss))
    a, b = grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]
    from scipy.optimize import minimize_scalar
    res = minimize_scalar(lambda g: _profile(lf, lS, g)[0], bounds=(a, b), method="bounded",
                          options={"xatol": 1e-6})
    lk = float(res.x) if res.fun <= rss[j] else float(grid[j])
    r, coef = _profile(lf, lS, lk)
    step = grid[1] - grid[0]
    return KneeFit(f_k=10.0 ** lk, log10_f_k=lk, level=10.0 ** coef[0], a_lo=float(coef[1]),
                   a_hi=float(coef[2]), rms=math.sqrt(r / lf.size), n_bins=int(lf.size),
                   f_lo=f_lo, f_hi=f_hi, at_edge=bool(lk <= lo + step or lk >= hi - step),
                   log_f=lf, log_S=lS)


def knee_over_records(records, **fit_kw):
    """The knee of each record (seed) and its mean +- standard error in log10.

    Parameters
    ----------
    records : sequence of (f, S) pairs
        Spectra of independent records, frequencies in one common unit.
    **fit_kw
        Passed to :func:`fit_knee` (``f_lo``, ``f_hi``, ``n_bins``, ``min_side``).

    Returns
    -------
    dict
        ``fits`` (list of KneeFit), ``log10_f_k`` and ``log10_f_k_err`` (mean
        and standard error over records; error NaN below two), ``f_k``
        (10**mean), ``a_lo``, ``a_hi`` (means), ``n`` (records), ``n_at_edge``
        (fits whose knee sits on a range limit), ``method``.
    """
    fits = [fit_knee(f, S, **fit_kw) for f, S in records]
    if not fits:
        raise ValueError("records must hold at least one spectrum")
    lk = np.array([k.log10_f_k for k in fits])
    err = float(np.std(lk, ddof=1) / math.sqrt(lk.size)) if lk.size >= 2 else math.nan
    return {"fits": fits, "log10_f_k": float(lk.mean()), "log10_f_k_err": err,
            "f_k": float(10.0 ** lk.mean()),
            "a_lo": float(np.mean([k.a_lo for k in fits])),
            "a_hi": float(np.mean([k.a_hi for k in fits])), "n": int(lk.size),
            "n_at_edge": int(sum(k.at_edge for k in fits)),
            "method": "mean +- standard error of log10 f_k over independent records (seeds)"}


def knee_scaling(lz, log10_f_k, log10_f_k_err):
    """Slope of log10 f_k against log10 Lz: weighted least squares.

    Parameters
    ----------
    lz : array_like, shape (m,)
        Pipe lengths, a (> 0, m >= 2 distinct).
    log10_f_k, log10_f_k_err : array_like, shape (m,)
        Knee (any fixed frequency unit) and its standard error; points with a
        non-finite value are dropped, non-finite or zero errors are replaced by
        the largest finite error (or 1 if none is); errors below
        :data:`MIN_ERR` are raised to it.

    Returns
    -------
    dict
        ``slope``, ``slope_err``, ``intercept``, ``chi2_dof`` (NaN for two
        points), ``n`` (points used), ``lz`` (those lengths).  The slope error
        is scaled by sqrt(chi2/dof) when that exceeds 1, so a scatter larger
        than the error bars widens it.
    """
    x = np.log10(np.asarray(lz, dtype=float))
    y = np.asarray(log10_f_k, dtype=float)
    e = np.asarray(log10_f_k_err, dtype=float)
    if not (x.shape == y.shape == e.shape):
        raise ValueError("lz, log10_f_k and log10_f_k_err must have one shape")
    ok = np.isfinite(x) & np.isfinite(y)
    x, y, e = x[ok], y[ok], e[ok]
    if np.unique(x).size < 2:
        raise ValueError(f"knee_scaling needs at least 2 distinct lengths, got {np.unique(x).size}")
    good = np.isfinite(e) & (e > 0)
    fill = float(e[good].max()) if np.any(good) else 1.0
    # seeds whose knees land on one binned point give a spread of ~1e-16 dex; the
    # knee is located on log bins ~0.1 dex wide, so errors are floored at 1e-3 dex
    e = np.maximum(np.where(good, e, fill), MIN_ERR)
    w = 1.0 / e ** 2
    A = np.column_stack([np.ones_like(x), x])
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    coef = cov @ (A.T @ (w * y))
    r = y - A @ coef
    dof = x.size - 2
    chi2_dof = float((w * r ** 2).sum() / dof) if dof > 0 else math.nan
    se = math.sqrt(cov[1, 1]) * (math.sqrt(chi2_dof) if dof > 0 and chi2_dof > 1 else 1.0)
    return {"slope": float(coef[1]), "slope_err": se, "intercept": float(coef[0]),
            "chi2_dof": chi2_dof, "n": int(x.size), "lz": [float(v) for v in 10.0 ** x]}


def knee_verdict(lz, log10_f_k, log10_f_k_err, n_long=3, z=2.0, x_name="Lz"):
    """Does the knee move as 1/Lz or settle at an Lz-independent value?

    Rules (``s`` the slope of :func:`knee_scaling`, ``sigma`` its error):

    - ``"periodicity"``: over all lengths ``|s + 1| <= z sigma`` and
      ``|s| > z sigma``, and over the ``n_long`` longest lengths the slope
      is not consistent with 0 (``|s_long| > z sigma_long``) - the knee keeps
      moving as 1/Lz to the longest pipe;
    - ``"intrinsic"``: over the ``n_long`` longest lengths ``|s_long| <= z
      sigma_long`` and ``|s_long + 1| > z sigma_long`` - the knee has
      settled; its value is the weighted mean of log10 f_k over those lengths;
    - ``"undecided"`` otherwise (error bars too wide), and whenever fewer than
      ``n_long`` lengths have a knee (the slope is then still given in ``all``).

    Parameters
    ----------
    lz, log10_f_k, log10_f_k_err : array_like, shape (m,)
        As in :func:`knee_scaling`; ``f_k`` in a frequency unit that does not
        depend on Lz (e.g. U0/a, not f/f0).
    n_long : int
        Longest lengths for the "settled" test (>= 2).
    z : float
        Standard errors that count as consistent.
    x_name : str
        What ``lz`` is, for the reason: the pipe length, or another length or
        time that the period sets (e.g. the return time Lz / V_c, a/U0).

    Returns
    -------
    dict
        ``verdict`` (one of :data:`VERDICTS`), ``reason`` (one line),
        ``all`` and ``long`` (:func:`knee_scaling` results, ``long`` None if
        fewer than 2 lengths), ``settled_log10_f_k`` and its ``_err``
        (weighted mean over the long lengths; NaN unless intrinsic).
    """
    if int(n_long) < 2:
        raise ValueError(f"n_long must be >= 2, got {n_long}")
    lz = np.asarray(lz, dtype=float)
    y = np.asarray(log10_f_k, dtype=float)
    e = np.asarray(log10_f_k_err, dtype=float)
    order = np.argsort(lz)
    lz, y, e = lz[order], y[order], e[order]
    ok = np.isfinite(y)
    lz, y, e = lz[ok], y[ok], e[ok]
    out = {"verdict": "undecided", "all": None, "long": None, "settled_log10_f_k": math.nan,
           "settled_log10_f_k_err": math.nan, "z": float(z), "n_long": int(n_long)}
    if np.unique(lz).size < 2:
        out["reason"] = f"{np.unique(lz).size} length(s) with a knee: no slope"
        return out
    if np.unique(lz).size < int(n_long):
        out["reason"] = (f"{np.unique(lz).size} lengths with a knee; the rules need at least "
                         f"n_long = {int(n_long)}")
        if np.unique(lz).size >= 2:
            out["all"] = knee_scaling(lz, y, e)
        return out
    allfit = knee_scaling(lz, y, e)
    out["all"] = allfit
    k = min(int(n_long), lz.size)
    longfit = knee_scaling(lz[-k:], y[-k:], e[-k:])
    out["long"] = longfit
    s, se = allfit["slope"], allfit["slope_err"]
    sl, sel = longfit["slope"], longfit["slope_err"]
    if abs(s + 1) <= z * se and abs(s) > z * se and abs(sl) > z * sel:
        out["verdict"] = "periodicity"
        out["reason"] = (f"slope {s:.2f} +- {se:.2f} over {x_name} {lz[0]:.4g}-{lz[-1]:.4g} "
                         "is -1 within "
                         f"{z:g} errors and not 0; over the longest {k}: {sl:.2f} +- {sel:.2f}")
    elif abs(sl) <= z * sel and abs(sl + 1) > z * sel:
        ee = np.where(np.isfinite(e[-k:]) & (e[-k:] > 0), e[-k:], np.nan)
        if np.all(np.isfinite(ee)):
            w = 1.0 / ee ** 2
            m = float((w * y[-k:]).sum() / w.sum())
            me = float(1.0 / math.sqrt(w.sum()))
        else:
            m = float(y[-k:].mean())
            me = float(np.std(y[-k:], ddof=1) / math.sqrt(k))
        out.update(verdict="intrinsic", settled_log10_f_k=m, settled_log10_f_k_err=me)
        out["reason"] = (f"slope over the longest {k} lengths "
                         f"({x_name} {lz[-k]:.4g}-{lz[-1]:.4g}) is "
                         f"{sl:.2f} +- {sel:.2f}: 0 within {z:g} errors and not -1")
    else:
        out["reason"] = (f"slope {s:.2f} +- {se:.2f} (all), {sl:.2f} +- {sel:.2f} (longest {k}): "
                         "neither rule holds at "
                         f"{z:g} errors")
    return out
