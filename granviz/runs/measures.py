"""Measures of one run file: the cluster measures of :mod:`granviz.analysis.clusters`
applied to a run file's frames and samples (:func:`measure_run`)."""

from __future__ import annotations

import math

import numpy as np

from granviz.analysis.clusters import (LINK_GAP, PATTERN_SMOOTHING, check_gap, cluster_labels,
                                       cluster_lifetime, collision_rate,
                                       density_correlation_length,
                                       horizontal_velocity_variance, internal_motion,
                                       overlap_depths, overlap_histogram, pattern_persistence,
                                       uniformity_index)
from granviz.analysis.density import cluster_speed, smooth_kymograph
from granviz.runs.runfile import open_run

__all__ = ["measure_run"]


def measure_run(path, t_start=None, gap=LINK_GAP, t_end=None):
    """All measures of :mod:`granviz.analysis.clusters` for one run file.

    Parameters
    ----------
    path : str or os.PathLike
        A run file (:func:`granviz.runs.runfile.open_run`) with at least two
        particle frames after ``t_start``.
    t_start : float, optional
        Measure from this time, a/U0 (default: half the run, so the
        transient from the random start is left out).
    gap : float
        Link gap of the clusters, a.
    t_end : float, optional
        Measure up to this time, a/U0 (frames, samples and kymograph rows
        with t <= t_end; default the whole file, e.g. when a longer run
        already stood in the file's place).

    Returns
    -------
    dict
        ``path``, ``params`` (SimParams), ``t_start``, ``t_last`` (a/U0),
        ``n_frames`` (used), ``dt_frame`` (a/U0);
        ``largest_cluster_fraction``, ``internal_motion``,
        ``horizontal_velocity_variance`` (U0^2): means over the frames;
        ``largest_cluster_fraction_series`` (per frame);
        ``cluster_lifetime``, ``cluster_lifetime_lower_bound`` (a/U0);
        ``collision_rate`` (events per sphere per a/U0, from the samples);
        ``v_bar`` (mean of the sample series, U0);
        ``uniformity_index`` (count rule slabs, else NaN);
        ``density_correlation_length`` (a);
        ``V_c`` (U0: the pattern's downward speed,
        :func:`granviz.analysis.density.cluster_speed` on the kymograph
        smoothed over :data:`granviz.analysis.clusters.PATTERN_SMOOTHING`, as in Table II);
        ``pattern_persistence`` (a/U0, :func:`granviz.analysis.clusters.pattern_persistence`);
        ``overlap`` (:func:`granviz.analysis.clusters.overlap_histogram` of the frames, wall included);
        ``overlap_steps`` (the simulation's own record over every step end
        of the whole run: :attr:`granviz.runs.runfile.RunFile.overlap_diagnostics`);
        ``contact`` (the run's contact mode, "exact" when the parameters
        have none).
    """
    g = check_gap(gap)
    with open_run(path) as rf:
        params = rf.params
        box = rf.box
        ft = rf.frame_times
        st = rf.sample_times
        t1 = math.inf if t_end is None else float(t_end) + 1e-9
        if math.isnan(t1):
            raise ValueError("t_end must be a time in a/U0, got nan")
        in_end = st <= t1
        t_last = float(st[in_end][-1]) if np.any(in_end) else math.nan
        t0 = 0.5 * t_last if t_start is None else float(t_start)
        sel = (ft >= t0 - 1e-9) & (ft <= t1)
        if np.count_nonzero(sel) < 2:
            upto = "" if t_end is None else f" to t = {float(t_end):g}"
            raise ValueError(f"{rf.path} has {int(np.count_nonzero(sel))} particle frame(s) "
                             f"from t = {t0:g}{upto}; measure_run needs at least 2")
        i0, i1 = int(np.flatnonzero(sel)[0]), int(np.flatnonzero(sel)[-1]) + 1
        pos = rf.positions[i0:i1]
        vel = rf.velocities[i0:i1]
        ft = ft[i0:i1]
        keep = (st >= t0 - 1e-9) & in_end
        ncoll = rf.n_collisions[keep]
        stimes = st[keep]
        vbar = rf.v_bar[keep]
        slab = rf.slab_density[keep]
        kt = rf.kymograph_times
        kymo = rf.kymograph[(kt >= t0 - 1e-9) & (kt <= t1)]
        dt_k = rf.kymograph_dt  # rows may be every few samples
        sampling = rf.sampling
        wall = rf.wall_positions
        overlap_steps = rf.overlap_diagnostics
    n = pos.shape[1]
    dt_frame = float(np.median(np.diff(ft)))
    labels = cluster_labels(pos, box, g)
    frac = (labels == 0).mean(axis=1)
    life = cluster_lifetime(labels, dt_frame)
    vb_frames = -vel[:, :, 2].mean(axis=1)
    motion = (internal_motion(pos, vel, box, gap=g) if np.all(vb_frames > 0)
              else np.full(len(ft), np.nan))
    lz = float(box[2])
    bin_h = lz / kymo.shape[1]
    if kymo.shape[0] >= 3:
        v_c = cluster_speed(smooth_kymograph(kymo, bin_h, PATTERN_SMOOTHING), bin_h, dt_k)
        persist = pattern_persistence(kymo, bin_h, dt_k)
    else:
        v_c = persist = math.nan
    return {
        "path": str(path), "params": params, "t_start": float(ft[0]), "t_last": t_last,
        "n_frames": int(len(ft)), "dt_frame": dt_frame, "gap": g,
        "largest_cluster_fraction": float(frac.mean()),
        "largest_cluster_fraction_series": frac,
        "internal_motion": float(np.nanmean(motion)) if np.any(np.isfinite(motion))
        else math.nan,
        "cluster_lifetime": life["lifetime"],
        "cluster_lifetime_lower_bound": life["lower_bound"],
        "horizontal_velocity_variance": float(np.mean(horizontal_velocity_variance(vel))),
        "collision_rate": collision_rate(ncoll, stimes, n),
        "v_bar": float(np.mean(vbar)),
        "uniformity_index": (uniformity_index(slab, n) if sampling.get("slab_rule") == "count"
                             else math.nan),
        "density_correlation_length": density_correlation_length(kymo, bin_h),
        "V_c": v_c, "pattern_persistence": persist,
        "overlap": overlap_histogram(overlap_depths(pos, box, wall)),
        "overlap_steps": overlap_steps,
        "contact": str(getattr(params, "contact", "exact")),
    }
