"""Power spectra of slab densities and their 1/f^alpha exponents.

Ichiki (1995, sec. 3) computes, for each of 20 slabs ("sub cells") of the
cell, the power spectrum of its density over the last 16384 samples with a
"Parzen window" (citing Numerical Recipes, 1st ed.), averages the 20
spectra, scales frequency by the lowest one, f0, and fits the slope alpha of
log S against log f between f_c = V_c / Lz and f_s = V-bar / (4 a).  This
module does exactly that and adds an honest error bar on alpha.

Windows
-------
The routine ``spctrm`` of Numerical Recipes, 1st ed. (Press et al. 1986,
sec. 12.7; Fortran and C editions of 1986/1988) calls "Parzen" the
triangular window.  Its book formula is ``w_j = 1 - |(j - N/2)/(N/2)|``; the
routine itself evaluates it with a half-sample shift,
``FACM = M - 0.5``, ``FACP = 1/(M + 0.5)``, ``N = 2M``, i.e.

    w_j = 1 - |(j - (N - 1)/2) / ((N + 1)/2)|,   j = 0 .. N - 1,

which is symmetric about the middle of the record and never exactly zero
(``w_0 = w_{N-1} = 2/(N + 1)``).  The 2nd edition (1992, sec. 13.4) renames
the window "Bartlett" and its ``spctrm`` uses ``FACM = M``, ``FACP = 1/M``,
the book formula literally: ``w_j = 1 - |(j - N/2)/(N/2)|``, ``w_0 = 0``.
:func:`triangular_window` gives both (``edition=1``, the default, being
what the paper cites); for N = 16384 they differ by at most 2/(N + 1) =
1.2e-4, and the fitted alpha by far less than its error.  SciPy's ``parzen`` is a different, cubic
B-spline window, available here as ``"parzen-cubic"``.

Normalisation
-------------
:func:`slab_spectrum` returns the one-sided power spectral density

    S(f_k) = c_k dt |X_k|^2 / sum_j w_j^2,   X_k = sum_j w_j x_j e^{-2 pi i j k / n},

with ``c_k = 2`` for ``0 < k < n/2`` and ``c_{n/2} = 1`` (Nyquist), so that
``sum_k S(f_k) f0`` is the mean square of the (mean-removed) series for any
window (the PSD normalisation by the window's sum of squares S2 of
Heinzel, Ruediger & Schilling 2002, "Spectrum and spectral density
estimation by the DFT").  Units: density^2 * (a/U0).  The exponent alpha
does not depend on this constant.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.signal

from granviz.analysis import density as _density
from granviz.checks import finite_array, positive_float, positive_int

__all__ = [
    "triangular_window",
    "window",
    "WINDOWS",
    "slab_spectrum",
    "AlphaFit",
    "fit_alpha",
    "alpha_with_error",
    "analyze_series",
]

N_LAST = 16384
"""Samples per spectrum in the paper (Ichiki 1995, sec. 3)."""

WINDOWS = ("triangular", "parzen-nr", "bartlett-nr2", "parzen-cubic", "hann", "none")


#: How the arrays of this module are named in error messages, by dimension.
_SHAPES = {1: "(n,)", 2: "(n_samples, n_series)", 3: "(n_samples, n_spheres, 3)"}


def _finite_array(x, name, ndims):
    return finite_array(x, name, ndims, shape_words=_SHAPES)


# ---------------------------------------------------------------------------
# windows
# ---------------------------------------------------------------------------

def triangular_window(n, edition=1):
    """The Numerical Recipes triangular ("Parzen", 1st ed.) data window.

    Parameters
    ----------
    n : int
        Window length (number of samples), at least 1.
    edition : {1, 2}, optional
        ``1`` (default): as evaluated by ``spctrm`` in Numerical Recipes, 1st
        ed. (Press et al. 1986, sec. 12.7, where it is called the Parzen
        window), ``w_j = 1 - |(j - (n-1)/2) / ((n+1)/2)|``.
        ``2``: the book formula as evaluated by the 2nd ed. (1992, sec. 13.4,
        eq. 13.4.13, "Bartlett window"), ``w_j = 1 - |(j - n/2) / (n/2)|``.

    Returns
    -------
    numpy.ndarray, shape (n,)
        ``w_j`` for ``j = 0 .. n - 1``.
    """
    n = positive_int(n, "n")
    j = np.arange(n, dtype=float)
    if edition == 1:
        return 1.0 - np.abs((j - 0.5 * (n - 1)) / (0.5 * (n + 1)))
    if edition == 2:
        return 1.0 - np.abs((j - 0.5 * n) / (0.5 * n))
    raise ValueError(f"edition must be 1 or 2, got {edition!r}")


def window(name="triangular", n=N_LAST):
    """A data window by name.

    Parameters
    ----------
    name : str, optional
        ``"triangular"`` (default) or its alias ``"parzen-nr"``: the NR 1st
        ed. window of :func:`triangular_window` (the paper's choice);
        ``"bartlett-nr2"``: the NR 2nd ed. form of the same window;
        ``"parzen-cubic"``: the cubic Parzen (de la Vallee Poussin) window,
        ``scipy.signal.windows.parzen(n, sym=False)``;
        ``"hann"``: ``scipy.signal.windows.hann(n, sym=False)``;
        ``"none"``: all ones.
    n : int, optional
        Length (default 16384).

    Returns
    -------
    numpy.ndarray, shape (n,)
    """
    n = positive_int(n, "n")
    if name in ("triangular", "parzen-nr"):
        return triangular_window(n, edition=1)
    if name == "bartlett-nr2":
        return triangular_window(n, edition=2)
    # periodic (sym=False) forms: the spectral-analysis convention
    if name == "parzen-cubic":
        return scipy.signal.windows.parzen(n, sym=False)
    if name == "hann":
        return scipy.signal.windows.hann(n, sym=False)
    if name == "none":
        return np.ones(n)
    raise ValueError(f"window must be one of {WINDOWS}, got {name!r}")


_window = window  # slab_spectrum's argument ``window`` shadows the function


# ---------------------------------------------------------------------------
# spectrum
# ---------------------------------------------------------------------------

def _periodograms(x, dt_sample, w):
    """One-sided PSD of each column of ``x`` (n, m), mean removed, windowed.

    Returns (n//2,) frequency indices 1..n/2 and the (n//2, m) PSDs, the
    normalisation of the module docstring.
    """
    n = x.shape[0]
    xw = (x - x.mean(axis=0, keepdims=True)) * w[:, None]
    power = np.abs(np.fft.rfft(xw, axis=0)[1:]) ** 2
    power *= 2.0 * dt_sample / np.sum(w * w)
    power[-1] *= 0.5  # Nyquist bin (n even) has no negative-frequency twin
    return np.arange(1, n // 2 + 1, dtype=float), power


#: Most values of one block of slab series transformed at a time (64 MB of float64):
#: a long pipe's record (10^6 samples of 320 slabs) goes column block by block.
BLOCK_VALUES = 1 << 23


def slab_spectrum(series, dt_sample, n_last=N_LAST, window="triangular"):
    """Slab-averaged power spectrum of density fluctuations (Ichiki 1995, sec. 3).

    The last ``n_last`` samples of each slab's series have their mean
    removed, are multiplied by the window, Fourier transformed (FFT) and
    turned into the one-sided PSD ``S(f_k) = c_k dt |X_k|^2 / sum w^2``
    (module docstring); the PSDs are averaged over the slabs.

    Parameters
    ----------
    series : array_like, shape (T, n_slabs) or (T,)
        Density of each slab per sample (e.g. :func:`granviz.analysis.density.slab_density`);
        integer counts are taken as they are (converted block by block).
    dt_sample : float
        Sampling interval, in a/U0 (the paper's is about 0.3).
    n_last : int or None, optional
        Number of final samples used (default 16384, the paper's); must be
        even and at most T.  ``None`` uses the largest even number <= T.
    window : str, optional
        Window name, see :func:`window` (default ``"triangular"``, the NR
        1st ed. "Parzen" window the paper cites).

    Returns
    -------
    f_over_f0 : numpy.ndarray, shape (n_last // 2,)
        Frequencies in units of ``f0 = 1 / (n_last dt_sample)``: 1, 2, ..., n_last/2.
    S : numpy.ndarray, shape (n_last // 2,)
        Slab-averaged one-sided PSD at those frequencies, in
        density^2 * (a/U0).

    Raises
    ------
    ValueError
        If ``series`` has the wrong shape or NaNs, ``dt_sample`` is not
        positive, or there are fewer than ``n_last`` samples (the message
        says how many there are and how many are needed).

    Notes
    -----
    Records of more than :data:`BLOCK_VALUES` values are transformed in
    blocks of whole slabs and the PSDs summed (the same mean to rounding);
    smaller ones, the paper's among them, in one go.
    """
    x = np.asarray(series) if isinstance(series, np.ndarray) and series.dtype.kind in "iu" \
        else _finite_array(series, "series", (1, 2))
    if x.ndim not in (1, 2) or x.size == 0:
        raise ValueError(f"series must have shape (n,) or (n_samples, n_series), "
                         f"got shape {x.shape}")
    if x.ndim == 1:
        x = x[:, None]
    dt_sample = positive_float(dt_sample, "dt_sample")
    n_have = x.shape[0]
    if n_last is None:
        n_last = n_have - n_have % 2
    n_last = positive_int(n_last, "n_last", minimum=4)
    if n_last % 2:
        raise ValueError(f"n_last must be even, got {n_last}")
    if n_have < n_last:
        raise ValueError(f"series has {n_have} samples but n_last={n_last} are needed; "
                         f"run longer or pass a smaller n_last")
    w = _window(window, n_last)
    x = x[-n_last:]
    cols = max(1, BLOCK_VALUES // n_last)
    if cols >= x.shape[1]:
        f, power = _periodograms(np.asarray(x, dtype=float), dt_sample, w)
        return f, power.mean(axis=1)
    total = 0.0
    for j in range(0, x.shape[1], cols):
        f, power = _periodograms(np.asarray(x[:, j:j + cols], dtype=float), dt_sample, w)
        total = total + power.sum(axis=1)
    return f, total / x.shape[1]


# ---------------------------------------------------------------------------
# exponent alpha
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class AlphaFit:
    """Result of :func:`fit_alpha` (also readable as ``fit["alpha"]``).

    Attributes
    ----------
    alpha : float
        Slope of log S against log f (negative for a red spectrum).
    alpha_err : float
        Its uncertainty; see ``err_method``.
    intercept : float
        log10 S at f = 1 (in the units of ``f``) on the fitted line.
    f_lo, f_hi : float
        Fit range, in the units of ``f``.
    n_bins : int
        Number of non-empty log-spaced bins that entered the fit.
    n_bins_requested : int
        Number of log-spaced bins asked for.
    err_method : str
        ``"regression"``: standard error of the least-squares slope from the
        scatter of the binned points about the line.  It treats bins as
        independent and knows nothing about the correlation between slabs
        or between records, so it is a measure of fit quality rather than of
        the statistical error of alpha.  ``"segments"``: standard error of
        ``alpha_mean``, the mean of alphas fitted to independent segments or
        seeds, ``std(ddof=1) / sqrt(n)`` -- the honest one (it is an error
        of ``alpha_mean``; ``alpha`` itself scatters somewhat more, see
        :func:`alpha_with_error`).
    log_f, log_S : numpy.ndarray, shape (n_bins,)
        Bin means of log10 f and log10 S that were fitted.
    alpha_segments : numpy.ndarray, shape (n_segments,)
        Alphas of the segments (empty for ``"regression"``).
    alpha_mean : float
        Their mean (NaN for ``"regression"``).
    """

    alpha: float
    alpha_err: float
    intercept: float
    f_lo: float
    f_hi: float
    n_bins: int
    n_bins_requested: int
    err_method: str = "regression"
    log_f: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    log_S: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    alpha_segments: np.ndarray = field(default_factory=lambda: np.zeros(0))
    alpha_mean: float = float("nan")

    def __getitem__(self, key):
        return getattr(self, key)

    def to_dict(self):
        """The fields as a plain dict."""
        return asdict(self)


def _binned_loglog(f, S, f_lo, f_hi, n_bins):
    """Bin means of log10 f and log10 S on ``n_bins`` log-spaced bins.

    Means of logs (not logs of means): for an exact power law the bin point
    lies on the line however the discrete frequencies fall in the bin, and
    the log-bias of a chi-square-distributed periodogram (-0.25 decades for
    one raw periodogram, less after averaging) is the same at every
    frequency, so it shifts the intercept but not the slope.
    """
    edges = np.geomspace(f_lo, f_hi, n_bins + 1)
    inside = (f >= f_lo) & (f <= f_hi)
    lf = np.log10(f[inside])
    lS = np.log10(S[inside])
    idx = np.clip(np.searchsorted(edges, f[inside], side="right") - 1, 0, n_bins - 1)
    counts = np.bincount(idx, minlength=n_bins)
    keep = counts > 0
    mean_lf = np.bincount(idx, weights=lf, minlength=n_bins)[keep] / counts[keep]
    mean_lS = np.bincount(idx, weights=lS, minlength=n_bins)[keep] / counts[keep]
    return mean_lf, mean_lS


def _line_fit(x, y):
    """Ordinary least squares y = a x + b; returns a, b and the slope's SE."""
    n = x.size
    xm = x.mean()
    sxx = np.sum((x - xm) ** 2)
    a = float(np.sum((x - xm) * (y - y.mean())) / sxx)
    b = float(y.mean() - a * xm)
    if n > 2:
        resid = y - (a * x + b)
        se = float(math.sqrt(np.sum(resid ** 2) / (n - 2) / sxx))
    else:
        se = float("nan")
    return a, b, se


def fit_alpha(f, S, f_lo, f_hi, n_bins=20, segments=None):
    """Exponent alpha of S ~ f^alpha between ``f_lo`` and ``f_hi``.

    The frequencies in ``[f_lo, f_hi]`` are grouped into ``n_bins``
    log-spaced bins; each non-empty bin gives one point (mean of log10 f,
    mean of log10 S); alpha is the ordinary least-squares slope through
    these points, every bin weighted equally so that each decade counts
    the same (the usual reading of a log-log spectrum, as in the paper's
    Table II).

    Parameters
    ----------
    f : array_like, shape (n_f,)
        Positive frequencies (any unit, e.g. f/f0).
    S : array_like, shape (n_f,)
        Spectrum at ``f``, positive in the fit range.
    f_lo, f_hi : float
        Fit range, same unit as ``f``; ``0 < f_lo < f_hi``.
    n_bins : int, optional
        Number of log-spaced bins (default 20); empty bins are skipped.
    segments : sequence of (f_seg, S_seg) pairs, optional
        Spectra of independent segments or seeds, with frequencies in the
        unit of ``f`` (a segment of 1/4 the length has f0 four times
        larger: multiply its f/f0 by 4).  If given, each is fitted
        the same way; ``alpha_mean`` is the mean of their alphas and
        ``alpha_err`` its standard error (``err_method="segments"``);
        otherwise ``alpha_err`` is the
        regression standard error (``err_method="regression"``, see
        :class:`AlphaFit` for why that is not a statistical error).

    Returns
    -------
    AlphaFit

    Raises
    ------
    ValueError
        On mismatched or non-finite ``f``/``S``, ``f_lo >= f_hi``, a range
        with fewer than 3 populated bins, or non-positive ``S`` in range.
    """
    ff = _finite_array(f, "f", (1,))
    SS = _finite_array(S, "S", (1,))
    if ff.shape != SS.shape:
        raise ValueError(f"f and S must have the same shape, got {ff.shape} and {SS.shape}")
    f_lo = positive_float(f_lo, "f_lo")
    f_hi = positive_float(f_hi, "f_hi")
    if f_lo >= f_hi:
        raise ValueError(f"f_lo must be below f_hi, got f_lo={f_lo} and f_hi={f_hi}")
    n_bins = positive_int(n_bins, "n_bins", minimum=3)
    inside = (ff >= f_lo) & (ff <= f_hi)
    if np.any(ff[inside] <= 0):
        raise ValueError("f must be positive in the fit range")
    if np.any(SS[inside] <= 0):
        raise ValueError("S must be positive in the fit range (a zero or negative "
                         "power cannot be put on a log scale)")
    lf, lS = _binned_loglog(ff, SS, f_lo, f_hi, n_bins)
    if lf.size < 3:
        raise ValueError(f"the range f_lo={f_lo:g} .. f_hi={f_hi:g} holds {lf.size} "
                         f"populated bin(s) of f; at least 3 are needed")
    alpha, intercept, se = _line_fit(lf, lS)

    err_method = "regression"
    seg_alphas = np.zeros(0)
    if segments is not None:
        seg_alphas = np.array([fit_alpha(fs, Ss, f_lo, f_hi, n_bins).alpha
                               for fs, Ss in segments])
        if seg_alphas.size < 2:
            raise ValueError(f"segments must hold at least 2 spectra, got {seg_alphas.size}")
        se = float(np.std(seg_alphas, ddof=1) / math.sqrt(seg_alphas.size))
        err_method = "segments"
    return AlphaFit(alpha=alpha, alpha_err=se, intercept=intercept, f_lo=f_lo, f_hi=f_hi,
                    n_bins=int(lf.size), n_bins_requested=n_bins, err_method=err_method,
                    log_f=lf, log_S=lS, alpha_segments=seg_alphas,
                    alpha_mean=float(seg_alphas.mean()) if seg_alphas.size else float("nan"))


def alpha_with_error(series, dt_sample, f_lo_over_f0, f_hi_over_f0, n_segments=4,
                     n_last=N_LAST, window="triangular", n_bins=20):
    """alpha with an honest error bar, from independent pieces of data.

    The 20 slabs of one run are strongly correlated (one cluster passes
    through all of them), so neither the scatter between slabs nor the
    regression error of one spectrum says how much alpha would change in
    another run.  Instead the data are cut into independent pieces:

    - one record (array): its last ``n_last`` samples are cut into
      ``n_segments`` contiguous segments of ``n_last // n_segments``
      samples (independent as long as they are longer than the cluster
      return time ``Lz / V_c``); each segment's slab-averaged spectrum is
      fitted over the same absolute frequency range;
    - several records (a list, e.g. independent seeds): each record's last
      ``n_last`` samples are fitted.

    ``alpha`` is the mean of the pieces' alphas and ``alpha_err`` its
    standard error, ``std(ddof=1) / sqrt(n_pieces)`` (with 4 pieces, a
    Student-t with 3 degrees of freedom: +-2 alpha_err covers about 86 %).
    The fit to the spectrum of the whole record (the paper's single
    spectrum; the record-averaged spectrum for a list) is returned as
    ``alpha_full``.  It is not more precise than the mean of the pieces:
    the low end of the fit range holds the same handful of frequencies in
    a piece as in the whole record, and those dominate the scatter of an
    equally weighted log-binned fit; on synthetic 1/f^1.4 noise (tests)
    ``alpha_full`` scatters 1.1 to 1.8 times as much as the mean of four
    segments, whose scatter ``alpha_err`` matches to within a factor 1.5.

    Parameters
    ----------
    series : array_like, shape (T, n_slabs), or list of such arrays
        Slab density series; a list is read as independent records.
    dt_sample : float
        Sampling interval, in a/U0.
    f_lo_over_f0, f_hi_over_f0 : float
        Fit range in units of ``f0 = 1 / (n_last dt_sample)`` of the full
        record (e.g. f_c/f0 and f_s/f0).
    n_segments : int, optional
        Number of segments of a single record (default 4, at least 2);
        ignored for a list.
    n_last : int or None, optional
        Samples used per record (default 16384; ``None``: all, made even).
    window : str, optional
        Window name (default ``"triangular"``).
    n_bins : int, optional
        Log-spaced bins of each fit (default 20).

    Returns
    -------
    dict
        ``"alpha"`` (mean of the pieces), ``"alpha_err"`` (its standard
        error), ``"alpha_pieces"``, ``"n_pieces"``, ``"method"``
        (``"segments"`` or ``"records"``), ``"alpha_full"`` and ``"fit"``
        (:class:`AlphaFit` of the full-record spectrum), ``"f_over_f0"`` and
        ``"S"`` (that spectrum), ``"f0"`` (U0/a).

    Raises
    ------
    ValueError
        On bad arguments, too few samples, or a fit range with fewer than
        3 populated bins in a piece.
    """
    dt_sample = positive_float(dt_sample, "dt_sample")
    lo = positive_float(f_lo_over_f0, "f_lo_over_f0")
    hi = positive_float(f_hi_over_f0, "f_hi_over_f0")
    if lo >= hi:
        raise ValueError(f"f_lo_over_f0 must be below f_hi_over_f0, got {lo} and {hi}")

    if isinstance(series, (list, tuple)):
        if len(series) < 2:
            raise ValueError(f"series as a list must hold at least 2 records, got {len(series)}")
        spectra = [slab_spectrum(s, dt_sample, n_last, window) for s in series]
        n_used = 2 * spectra[0][0].size
        if any(2 * f.size != n_used for f, _ in spectra):
            raise ValueError("series records give spectra of different lengths; pass n_last")
        f_full = spectra[0][0]
        S_full = np.mean([S for _, S in spectra], axis=0)
        pieces = spectra
        scale = 1.0
        method = "records"
    else:
        x = _finite_array(series, "series", (1, 2))
        n_segments = positive_int(n_segments, "n_segments", minimum=2)
        f_full, S_full = slab_spectrum(x, dt_sample, n_last, window)
        n_used = 2 * f_full.size
        seg_len = (n_used // n_segments) & ~1
        if seg_len < 8:
            raise ValueError(f"n_segments={n_segments} leaves segments of {seg_len} samples; "
                             "use fewer segments")
        tail = x[-n_used:]
        pieces = [slab_spectrum(tail[i * seg_len:(i + 1) * seg_len], dt_sample, seg_len, window)
                  for i in range(n_segments)]
        # a segment's f0 is n_used/seg_len times the full record's
        scale = n_used / seg_len
        method = "segments"

    fit = fit_alpha(f_full, S_full, lo, hi, n_bins)
    piece_alphas = np.array([fit_alpha(f, S, lo / scale, hi / scale, n_bins).alpha
                             for f, S in pieces])
    err = float(np.std(piece_alphas, ddof=1) / math.sqrt(piece_alphas.size))
    return {"alpha": float(piece_alphas.mean()), "alpha_err": err,
            "alpha_pieces": piece_alphas, "n_pieces": int(piece_alphas.size),
            "method": method, "alpha_full": fit.alpha, "fit": fit,
            "f_over_f0": f_full, "S": S_full, "f0": 1.0 / (n_used * dt_sample)}


# ---------------------------------------------------------------------------
# everything of Table II from one run
# ---------------------------------------------------------------------------

def analyze_series(slab_series, z_kymo_or_kymo, v, lz, dt_sample, slab_height=4.0,
                   n_last=N_LAST, window="triangular", n_bins=20, n_segments=4,
                   kymo_input="auto", kymo_bins=80, kymo_rule="volume", max_lag=None,
                   vc_bin=None, kymo_dt=None):
    """V_c, V-bar, f_c/f0, f_s/f0 and alpha of one run (Ichiki 1995, Table II).

    Definitions (Ichiki 1995, sec. 3): ``f0 = 1 / (n_last dt_sample)``,
    ``f_c = V_c / Lz`` (return time of the cluster), ``f_s = V-bar /
    slab_height`` (time to cross one slab); alpha is fitted between them on
    the slab-averaged spectrum (:func:`alpha_with_error`).  The kinematic
    inputs (``z_kymo_or_kymo``, ``v``) are used over all frames given, so
    pass the steady part of the run.

    Parameters
    ----------
    slab_series : array_like, shape (T, n_slabs)
        Slab densities per sample (:func:`granviz.analysis.density.slab_density`).
    z_kymo_or_kymo : array_like, shape (T_k, N, 3), (T_k, N) or (T_k, n_bins)
        Either positions (all components, or z heights only) from which a
        kymograph of ``kymo_bins`` bins is built, or a kymograph itself;
        rows ``kymo_dt`` apart.
    v : array_like, shape (T_v, N, 3) or (T_v, N)
        Velocities (or their z components), in U0.
    lz : float
        Cell period along z, in a.
    dt_sample : float
        Sampling interval, in a/U0 (0.3 in the paper).
    slab_height : float, optional
        Height of a slab, in a (default 4, the paper's "4a").
    n_last, window, n_bins, n_segments
        As in :func:`alpha_with_error`.
    kymo_input : {"auto", "positions", "kymograph"}, optional
        How to read ``z_kymo_or_kymo``.  ``"auto"``: a 3-D array is positions;
        a 2-D array is taken as a kymograph if every row has the same sum
        (a kymograph conserves the number of spheres) and otherwise refused,
        because (T, N) heights and a (T, n_bins) kymograph cannot be told
        apart by shape: say ``"positions"`` for heights.
    kymo_bins : int, optional
        Bins of the kymograph built from positions (default 80).
    kymo_rule : {"volume", "count"}, optional
        Density rule of that kymograph (default ``"volume"``).
    max_lag : int, optional
        Passed to :func:`granviz.analysis.density.cluster_speed_detail`.
    vc_bin : float, optional
        Height (a) over which the kymograph is smoothed (periodic moving
        sum) before V_c is measured (default ``slab_height``, the scale of
        the density the spectrum sees). On 1 a bins a weak wave
        (paper run (d)) decorrelates within ~25 a/U0 and the estimator
        follows single spheres instead (measured: V_c 0.516 on 1 a bins,
        0.233 on 4 a bins; runs (b), (c) agree at both scales).
    kymo_dt : float, optional
        Time between the rows of ``z_kymo_or_kymo``, a/U0 (default
        ``dt_sample``; a run file may keep a kymograph row only every few
        samples, :attr:`granviz.runs.runfile.RunFile.kymograph_dt`).

    Returns
    -------
    dict
        ``"V_c"``, ``"V_bar"`` (U0); ``"f0"`` (U0/a); ``"f_c_over_f0"``,
        ``"f_s_over_f0"``; ``"alpha"`` and ``"alpha_err"`` (mean over
        ``n_segments`` segments and its standard error, see
        :func:`alpha_with_error`); ``"alpha_full"`` (fit to the single
        spectrum of the last ``n_last`` samples, the paper's procedure);
        ``"f_over_f0"``, ``"S"`` (that spectrum);
        ``"fit_range_over_f0"`` (the range actually fitted, clipped to the
        available frequencies); ``"alpha_detail"`` (the dict of
        :func:`alpha_with_error`, or None); ``"fit"`` (:class:`AlphaFit` of
        the single spectrum, for drawing its line, or None); ``"n_last"``,
        ``"dt_sample"``, ``"window"``; ``"cluster"`` (the dict of
        :func:`granviz.analysis.density.cluster_speed_detail`); ``"note"`` (why alpha
        is NaN, when it is: no moving pattern, or an empty fit range, as for
        the paper's uniform run (e)).
    """
    lz = positive_float(lz, "lz")
    dt_sample = positive_float(dt_sample, "dt_sample")
    slab_height = positive_float(slab_height, "slab_height")
    if kymo_input not in ("auto", "positions", "kymograph"):
        raise ValueError(f"kymo_input must be 'auto', 'positions' or 'kymograph', "
                         f"got {kymo_input!r}")
    zk = _finite_array(z_kymo_or_kymo, "z_kymo_or_kymo", (2, 3))
    if kymo_input == "auto":
        if zk.ndim == 3:
            kymo_input = "positions"
        else:
            sums = zk.sum(axis=1)
            if np.ptp(sums) <= 1e-9 * max(1.0, float(np.abs(sums).max())):
                kymo_input = "kymograph"
            else:
                raise ValueError(
                    "z_kymo_or_kymo is 2-D but its rows do not have equal sums, so it is "
                    "not a kymograph; pass kymo_input='positions' if it holds (T, N) heights")
    if kymo_input == "positions":
        if zk.ndim == 3:
            if zk.shape[2] != 3:
                raise ValueError(f"z_kymo_or_kymo as positions must have shape (T, N, 3) "
                                 f"or (T, N), got {zk.shape}")
            zk = zk[..., 2]
        kymo = _density.kymograph(zk, lz, n_bins=kymo_bins, rule=kymo_rule)
    else:
        if zk.ndim != 2:
            raise ValueError(f"z_kymo_or_kymo as a kymograph must have shape (T, n_bins), "
                             f"got {zk.shape}")
        kymo = zk

    vc_bin = slab_height if vc_bin is None else positive_float(vc_bin, "vc_bin")
    kymo_vc = _density.smooth_kymograph(kymo, lz / kymo.shape[1], vc_bin)
    kymo_dt = dt_sample if kymo_dt is None else positive_float(kymo_dt, "kymo_dt")
    cluster = _density.cluster_speed_detail(kymo_vc, lz / kymo_vc.shape[1], kymo_dt,
                                            max_lag=max_lag)
    v_c = cluster["speed"]
    v_bar = _density.mean_settling_speed(v)

    f_over_f0, S = slab_spectrum(slab_series, dt_sample, n_last, window)
    n_used = 2 * f_over_f0.size
    f0 = 1.0 / (n_used * dt_sample)
    f_c0 = v_c / lz / f0
    f_s0 = v_bar / slab_height / f0

    alpha = alpha_err = alpha_full = float("nan")
    detail = None
    note = ""
    lo, hi = max(f_c0, 1.0), min(f_s0, float(f_over_f0[-1]))
    if not (np.isfinite(f_c0) and f_c0 > 0):
        note = "no downward-moving density pattern (V_c is not positive): no fit range"
    elif not (f_s0 > 0):
        note = "V_bar is not positive: no fit range"
    elif not lo < hi:
        note = f"empty fit range f/f0 = {lo:g} .. {hi:g}"
    else:
        try:
            detail = alpha_with_error(slab_series, dt_sample, lo, hi, n_segments=n_segments,
                                      n_last=n_used, window=window, n_bins=n_bins)
            alpha, alpha_err = detail["alpha"], detail["alpha_err"]
            alpha_full = detail["alpha_full"]
        except ValueError as exc:  # too few frequencies in range, e.g. f_c ~ f_s
            note = f"alpha not fitted: {exc}"
    return {"V_c": v_c, "V_bar": v_bar, "f0": f0, "f_c_over_f0": f_c0,
            "f_s_over_f0": f_s0, "alpha": alpha, "alpha_err": alpha_err,
            "alpha_full": alpha_full,
            "f_over_f0": f_over_f0, "S": S, "fit_range_over_f0": (lo, hi),
            "alpha_detail": detail, "fit": detail["fit"] if detail else None,
            "cluster": cluster, "note": note,
            "n_last": n_used, "dt_sample": dt_sample, "window": window}
