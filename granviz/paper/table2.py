"""Table II statistics: the paper's analysis of each run file, over seeds.

- :func:`analyze_run` turns one run file into V_c, V-bar, f_c/f0, f_s/f0
  and alpha, as in the paper (Ichiki 1995, sec. 3);
- :func:`seed_stat` is the mean and standard error over seeds;
- :func:`summarize_runs` turns the analyses of many seeds into the
  numbers of Table II, and :func:`compare_with_paper` puts them next to
  :data:`granviz.paper.table1.PAPER_TABLE2`;
- :func:`transient_time` measures the transient from the random start.

Error bars
----------
With K >= 2 seeds every quantity is the mean over seeds and its error the
standard error ``std(ddof=1) / sqrt(K)``. alpha is fitted on each seed's
spectrum over one common range [f_c, f_s] (from the seed means of V_c and
V-bar), via :func:`granviz.analysis.spectra.alpha_with_error` with a list of
records. With one seed the record is cut into 4 segments instead (the
method of :func:`granviz.analysis.spectra.alpha_with_error`; V_c and V-bar
are then also taken per segment).
"""

from __future__ import annotations

import math
import os

import numpy as np

from granviz.analysis.density import smooth_kymograph
from granviz.paper.table1 import N_LAST, PAPER_ALPHA_ERR, PAPER_TABLE2, QUANTITIES
from granviz.runs.sampling import DT_SAMPLE

__all__ = ["transient_time", "analyze_run", "seed_stat", "summarize_runs",
           "compare_with_paper", "choose_n_last"]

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
        Slab densities, sampled every ``dt_sample``, from t = 0 (float, or
        integer counts as a compact run file stores them).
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
    s = np.asarray(slab_series)
    if s.dtype.kind not in "fiu":
        s = s.astype(float)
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
    # the variance across slabs, sample block by sample block (each row alone, so
    # bitwise the whole array's; integer counts are converted a block at a time)
    rows = max(1, (1 << 22) // max(1, s.shape[1]))
    var = np.concatenate([np.asarray(s[i:i + rows], dtype=float).var(axis=1)
                          for i in range(0, s.shape[0], rows)])
    out = 0.0
    for q in (var, vb):
        qs = np.convolve(q, np.ones(w) / w, mode="valid")
        m = float(np.mean(q[q.size // 2:]))
        # floor: a constant series (V-bar of run (e)) has s = 0 up to rounding
        tol = max(band * float(np.std(qs[qs.size // 2:])), 1e-9 * float(np.max(np.abs(q))))
        inside = np.nonzero(np.abs(qs - m) <= tol)[0]
        i = int(inside[0]) if inside.size else qs.size - 1
        if i > 0:
            out = max(out, (i + 0.5 * (w - 1)) * dt_sample)
    return float(out)


def choose_n_last(n_samples, n_last):
    """Samples of the spectral record: ``n_last`` checked, or the largest power of two that fits."""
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
        bins, no smoothing); ``kymo_dt`` (a/U0 between kymograph rows: dt_sample,
        or a multiple where the file keeps a row every few samples); the arrays
        ``slab`` (n_last, n_slabs), ``slab_volume`` (same, volume rule from the
        kymograph, or None when the kymograph skips samples), ``kymo`` (the
        kymograph rows of those samples, (n_last, n_bins) with a row at every
        sample), ``v_bar`` (n_last,); and ``kymo_fig``/``t_fig`` when
        ``kymo_t_max`` is given.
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
        vb_all = rf.v_bar[:n_samples]
        dt_s = rf.dt_sample
        n = choose_n_last(n_samples, n_last)
        # the kymograph rows of samples 0 .. n_samples - 1 (every sample, or every
        # kymograph_every-th) and of the record's samples
        k_all = rf.kymograph_slice(0, n_samples)
        k_rec = rf.kymograph_slice(n_samples - n, n_samples)
        kymo_all = rf.kymograph[:k_all.stop]
        kymo_times = rf.kymograph_times[:k_all.stop]
        kymo_dt = rf.kymograph_dt
        every = rf.kymograph_every
    times = times[:n_samples]
    lz = float(params.box[2])
    n_slabs, n_bins = int(sm["n_slabs"]), int(sm["n_bins"])
    slab_h = lz / n_slabs
    slab, kymo, vb = slab_all[-n:], kymo_all[k_rec], vb_all[-n:]
    vc_bin = slab_h if vc_bin is None else vc_bin
    res = analyze_series(slab, kymo, -vb[:, None], lz, dt_s, slab_height=slab_h, n_last=n,
                         window=window, kymo_input="kymograph", vc_bin=vc_bin,
                         kymo_dt=kymo_dt)
    slab_volume = None
    if sm["kymograph_rule"] == "volume" and n_bins % n_slabs == 0 and every == 1:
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
           "vc_bin": float(vc_bin), "kymo_bin": lz / n_bins, "kymo_dt": kymo_dt,
           "V_c_unsmoothed": cluster_speed(kymo, lz / n_bins, kymo_dt)}
    for k in ("V_c", "V_bar", "f_c_over_f0", "f_s_over_f0", "alpha", "alpha_err",
              "alpha_full", "note"):
        out[k] = res[k]
    if kymo_t_max is not None:
        sel = kymo_times <= float(kymo_t_max) + 1e-9
        out["kymo_fig"], out["t_fig"] = kymo_all[sel], kymo_times[sel]
    return out


def seed_stat(values, method):
    """Mean and standard error over the finite ``values`` (one per seed).

    Returns a dict: ``mean``, ``err`` (NaN below two values), ``values``,
    ``n`` (finite values) and ``method`` (a label of how they were taken).
    """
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
                            a0["kymo_bin"], a0.get("kymo_dt", dt_s)) for kk in kymo_seg]
        vb = [float(np.mean(v)) for v in _segments(a0["v_bar"], n_segments)]
        pieces = {"count": _segments(a0["slab"], n_segments)}
        if a0["slab_volume"] is not None:
            pieces["volume"] = _segments(a0["slab_volume"], n_segments)
        scale = n / pieces["count"][0].shape[0]
    out = {"label": None, "n_seeds": k, "seeds": [int(a["params"].seed) for a in analyses],
           "n_last": n, "f0": f0, "dt_sample": dt_s}
    out["V_c"] = seed_stat(vc, method)
    out["V_bar"] = seed_stat(vb, method)
    out["f_c_over_f0"] = seed_stat(np.asarray(vc, float) / lz / f0, method)
    out["f_s_over_f0"] = seed_stat(np.asarray(vb, float) / h / f0, method)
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
            out["sensitivity"]["alpha_volume_rule"] = seed_stat(
                _alpha_over(pieces["volume"], dt_s, lo, hi, window, scale), method)
        out["sensitivity"]["alpha_parzen_cubic"] = seed_stat(
            _alpha_over(pieces["count"], dt_s, lo, hi, "parzen-cubic", scale), method)
        if 2.0 * lo < hi:
            # the fit starts on the cluster's own spectral peak at f_c; from 2 f_c it
            # does not (run (c) has a sharp peak there)
            out["sensitivity"]["alpha_from_2fc"] = seed_stat(
                _alpha_over(pieces["count"], dt_s, 2.0 * lo, hi, window, scale), method)
        out["sensitivity"]["alpha_unbinned"] = seed_stat(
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
                out["sensitivity"]["alpha_mean_of_segments"] = seed_stat(seg, "seeds")
    _unsmoothed_v_c(out, analyses, method, n_segments, lz, dt_s, f0, hi, window, scale, pieces)
    out["alpha"] = seed_stat(alpha_vals, method)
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
        vc = [cluster_speed(kk, a0["kymo_bin"], a0.get("kymo_dt", dt_s))
              for kk in _segments(a0["kymo"], n_segments)]
    st = seed_stat(vc, method)
    out["sensitivity"]["V_c_unsmoothed"] = st
    f_c0 = st["mean"] / lz / f0
    if np.isfinite(f_c0) and max(f_c0, 1.0) < hi:
        out["sensitivity"]["alpha_unsmoothed_V_c"] = seed_stat(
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
