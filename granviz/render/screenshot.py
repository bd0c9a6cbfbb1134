"""PNG pictures of a run's three panels: kymograph, particles, spectrum.

Headless (:func:`three_panel_png`): matplotlib (Agg) and PyVista off-screen,
no browser and no display, e.g. on a cluster node. The run is a run file, or
a new simulation to ``t_end`` (:func:`simulate`). The screenshot of the
served dashboard in a browser is :func:`granviz.cli.browser.browser_screenshot`
(the command line's layer, above the dashboard).

The headless spectrum is the one the dashboard shows: the slab-averaged
spectrum of the largest power of two of samples (at most 16384), with
alpha fitted between f_c and f_s (:func:`granviz.analysis.spectra.analyze_series`).
"""

from __future__ import annotations

import math
import os
import tempfile

import numpy as np

from granviz.analysis.spectra import N_LAST

__all__ = ["simulate", "spectrum_of_run", "three_panel_figure_of_run", "three_panel_png"]

MIN_SAMPLES = 256
MAX_SAMPLES = N_LAST  # the paper's spectrum length
VC_ROWS = 2048


def simulate(params, t_end, out=None, progress=True):
    """Run ``params`` to ``t_end`` into a run file; returns its path.

    ``out`` None writes into a new temporary directory (the caller removes
    it, see :func:`three_panel_png`).
    """
    from granviz.runs.runner import run_to_file

    if out is None:
        out = os.path.join(tempfile.mkdtemp(prefix="granviz-shot-"), "run.h5")
    run_to_file(params, t_end, out, progress=progress, force=True)
    return out


def _upto(rf, t_end):
    times = rf.sample_times
    ns = len(times) if t_end is None else int(np.searchsorted(times, t_end + 1e-9))
    ft = rf.frame_times
    nf = len(ft) if t_end is None else int(np.searchsorted(ft, t_end + 1e-9))
    return ns, nf


def spectrum_of_run(slab, kymo, v_bar, lz, dt_sample, slab_height, kymo_dt=None):
    """Spectrum and fit of the newest samples, or None if there are too few.

    Parameters
    ----------
    slab : (T, n_slabs) array
    kymo : (T_k, n_bins) array
        Kymograph rows ``kymo_dt`` apart, the last at the last sample.
    v_bar : (T,) array
        Mean downward speed per sample, U0.
    lz, dt_sample, slab_height : float
        Cell height (a), sampling interval (a/U0), slab height (a).
    kymo_dt : float, optional
        Time between kymograph rows, a/U0 (default ``dt_sample``).

    Returns
    -------
    dict or None
        The :func:`granviz.analysis.spectra.analyze_series` result (``f_over_f0``,
        ``S``, ``fit``, ``f_c_over_f0``, ``f_s_over_f0``, ``alpha``, ...).
    """
    from granviz.analysis.spectra import analyze_series

    n = len(slab)
    if n < MIN_SAMPLES:
        return None
    n_used = min(1 << (n.bit_length() - 1), MAX_SAMPLES)
    try:
        return analyze_series(np.asarray(slab[-n_used:], float),
                              np.asarray(kymo[-min(n, VC_ROWS):], float),
                              -np.asarray(v_bar[-n_used:], float)[:, None], lz, dt_sample,
                              slab_height=slab_height, n_last=n_used, kymo_input="kymograph",
                              kymo_dt=kymo_dt)
    except ValueError:
        return None


def three_panel_figure_of_run(path, t_end=None, color_by="speed"):
    """The three-panel figure (1280 x 800 px) of a run file up to ``t_end``.

    Parameters
    ----------
    path : str or os.PathLike
        Run file.
    t_end : float, optional
        Show the run up to this time, a/U0 (default: all of it).
    color_by : {"speed", "density"}
        Colour of the spheres.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    granviz.runs.runfile.RunFileError
        A bad file, or one with no sample or frame before ``t_end``.
    """
    from granviz.render.figures import three_panel_figure
    from granviz.render.particles import ParticleRenderer
    from granviz.runs.runfile import RunFileError, open_run

    with open_run(path) as rf:
        ns, nf = _upto(rf, t_end)
        if ns < 2 or nf < 1:
            raise RunFileError(f"{rf.path}: fewer than 2 samples or no particle frame "
                               f"up to t = {t_end:g}" if t_end is not None else
                               f"{rf.path}: fewer than 2 samples or no particle frame")
        p = rf.params
        box = rf.box
        rows = rf.kymograph_slice(0, ns)  # a row every sample, or every few
        t = rf.kymograph_times[rows]
        kymo = rf.kymograph[rows]
        kymo_dt = rf.kymograph_dt
        slab = rf.slab_density[:ns]
        v_bar = rf.v_bar[:ns]
        pos = rf.positions[nf - 1]
        vel = rf.velocities[nf - 1]
        t_frame = float(rf.frame_times[nf - 1])
        wall = rf.wall_positions
        dt_s = rf.dt_sample
    lz = float(box[2])
    res = spectrum_of_run(slab, kymo, v_bar, lz, dt_s, lz / slab.shape[1], kymo_dt)
    with ParticleRenderer(box, window_size=(260, 900), color_by=color_by,
                          multi_samples=4) as r:
        img = r.render(pos, vel, wall if len(wall) else None)
    st = "inf" if math.isinf(p.st) else f"{p.st:g}"
    title = (f"St' = {st}, N = {p.n}, hydro = {p.hydro}{', wall' if p.wall else ''}, "
             f"seed = {p.seed}; particles at t = {t_frame:g} a/U0")
    if res is None:
        return three_panel_figure(kymo, t, lz, img, None, None, title=title)
    fit = res["fit"]
    fc, fs = res["f_c_over_f0"], res["f_s_over_f0"]
    ok = lambda v: v if (v is not None and np.isfinite(v) and v > 0) else None  # noqa: E731
    return three_panel_figure(kymo, t, lz, img, res["f_over_f0"], res["S"], fit=fit,
                              f_c=ok(fc), f_s=ok(fs), title=title)


def three_panel_png(out, *, params=None, run=None, t_end=None, color_by="speed",
                    progress=True):
    """Write the headless three-panel PNG of a run file or of a new run.

    Parameters
    ----------
    out : str or os.PathLike
        PNG to write.
    params : sim.SimParams, optional
        Simulate these to ``t_end`` (required then) ...
    run : str or os.PathLike, optional
        ... or show this run file (up to ``t_end`` if given).
    t_end : float, optional
    color_by : {"speed", "density"}
    progress : bool
        Progress bar of the simulation on stderr.

    Returns
    -------
    str
        ``out``.
    """
    from granviz.render.figures import save_png

    if (params is None) == (run is None):
        raise ValueError("give exactly one of params (a new run) and run (a run file)")
    tmp = None
    try:
        if run is None:
            if t_end is None or not t_end > 0:
                raise ValueError(f"t_end must be a positive time for a new run, got {t_end!r}")
            run = simulate(params, t_end, progress=progress)
            tmp = os.path.dirname(run)
        fig = three_panel_figure_of_run(run, t_end=t_end, color_by=color_by)
        save_png(fig, out)
    finally:
        if tmp is not None:
            import shutil
            shutil.rmtree(tmp, ignore_errors=True)
    return os.fspath(out)
