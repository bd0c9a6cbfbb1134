"""Matplotlib figures: kymographs, spectra, the three-panel view, Figs. 1-2.

Everything here builds :class:`matplotlib.figure.Figure` objects directly and
draws them with the Agg canvas, never through ``pyplot``: no global figure
state, so figures can be made from any thread (the dashboard, the headless
``screenshot`` command, the report). Each plotting function takes an optional
target ``ax`` and returns it.

Conventions (the README's "The model"): time in a/U0, z in a, frequency in units of
f0 = 1 / (n_samples dt_s), spectra S(f) in arbitrary units.
Kymographs are arrays of shape ``(n_times, n_z)``: one density profile along
z per sampled time, as the density module produces them.
"""

from __future__ import annotations

import base64
import io

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "plot_kymograph",
    "plot_spectrum",
    "three_panel_figure",
    "fig1_kymographs",
    "fig2_spectra",
    "save_png",
    "fig_to_png_bytes",
    "png_to_data_uri",
    "figure_to_array",
]

#: Size of :func:`three_panel_figure` in inches at :data:`DPI` -> 1280 x 800 px.
THREE_PANEL_SIZE = (12.8, 8.0)
DPI = 100

_FIT_KEYS = ("alpha", "alpha_err", "intercept", "f_lo", "f_hi")


def _new_axes(figsize=(6.4, 4.8)):
    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig.add_subplot()


def _check_kymo(kymo, t, z_edges_or_lz):
    k = np.asarray(kymo, dtype=float)
    if k.ndim != 2 or min(k.shape) < 1:
        raise ValueError(f"kymo must be a 2-D (n_times, n_z) array, got shape {k.shape}")
    tt = np.asarray(t, dtype=float)
    if tt.ndim != 1 or len(tt) != k.shape[0]:
        hint = " (is kymo transposed? expected (n_times, n_z))" \
            if tt.ndim == 1 and len(tt) == k.shape[1] else ""
        raise ValueError(
            f"t must be 1-D with len(t) == kymo.shape[0] = {k.shape[0]}, "
            f"got shape {tt.shape}{hint}")
    if len(tt) > 1 and np.any(np.diff(tt) <= 0):
        raise ValueError("t must be strictly increasing")
    z = np.asarray(z_edges_or_lz, dtype=float)
    if z.ndim == 0:
        if not (np.isfinite(z) and z > 0):
            raise ValueError(f"z_edges_or_lz as Lz must be positive, got {float(z)}")
        z = np.linspace(0.0, float(z), k.shape[1] + 1)
    elif z.shape != (k.shape[1] + 1,):
        raise ValueError(
            f"z_edges_or_lz must be Lz or {k.shape[1] + 1} bin edges "
            f"(kymo.shape[1] + 1), got shape {z.shape}")
    elif np.any(np.diff(z) <= 0):
        raise ValueError("z_edges_or_lz edges must be strictly increasing")
    return k, tt, z


def _time_edges(t):
    if len(t) == 1:
        return np.array([t[0] - 0.5, t[0] + 0.5])
    mid = 0.5 * (t[1:] + t[:-1])
    return np.concatenate([[t[0] - (mid[0] - t[0])], mid, [t[-1] + (t[-1] - mid[-1])]])


def plot_kymograph(kymo, t, z_edges_or_lz, ax=None, cmap="gray_r", vmin=0.0,
                   vmax=None, colorbar=False, density_label="density"):
    """Spatiotemporal density pattern: z upwards against time (the paper's Fig. 1).

    Parameters
    ----------
    kymo : array_like, shape (n_times, n_z)
        Density in each z bin at each sampled time (count or volume per bin;
        the label says which).
    t : array_like, shape (n_times,)
        Sample times, in a/U0, increasing.
    z_edges_or_lz : float or array_like, shape (n_z + 1,)
        Cell height Lz (uniform bins from 0 to Lz) or the bin edges, in a.
    ax : matplotlib.axes.Axes, optional
        Target; a new figure is made when None.
    cmap : str
        Colormap; the default ``gray_r`` draws high density dark, as in the
        paper ("dark regions correspond to high densities").
    vmin, vmax : float, optional
        Colour limits; vmax defaults to the largest value of ``kymo``.
    colorbar : bool
        Add a colour bar labelled ``density_label``.
    density_label : str
        Colour bar label.

    Returns
    -------
    matplotlib.axes.Axes
    """
    k, tt, z = _check_kymo(kymo, t, z_edges_or_lz)
    ax = _new_axes() if ax is None else ax
    if vmax is None:
        vmax = float(np.nanmax(k)) if np.any(np.isfinite(k)) else 1.0
        if vmax <= vmin:
            vmax = vmin + 1.0
    te = _time_edges(tt)
    dt = np.diff(tt)
    uniform = (len(tt) < 3 or np.allclose(dt, dt[0], rtol=1e-6)) and \
        np.allclose(np.diff(z), z[1] - z[0], rtol=1e-6)
    if uniform:
        # imshow resamples on draw: fast for the ~20000 x 20 kymographs of a
        # full run, where pcolormesh would draw every cell; "antialiased"
        # filters when downsampling instead of dropping samples.
        im = ax.imshow(k.T, origin="lower", aspect="auto", cmap=cmap,
                       vmin=vmin, vmax=vmax, interpolation="antialiased",
                       extent=(te[0], te[-1], z[0], z[-1]))
    else:
        im = ax.pcolormesh(te, z, k.T, cmap=cmap, vmin=vmin, vmax=vmax,
                           shading="flat")
    ax.set_xlim(te[0], te[-1])
    ax.set_ylim(z[0], z[-1])
    ax.set_xlabel("time t  (a/U0)")
    ax.set_ylabel("z  (a)")
    if colorbar:
        ax.figure.colorbar(im, ax=ax, label=density_label)
    return ax


def _check_fit(fit):
    """Fit values as floats from a dict or an object with those attributes
    (e.g. :class:`granviz.analysis.spectra.AlphaFit`)."""
    if fit is None:
        return None
    out, missing = {}, []
    for key in _FIT_KEYS:
        try:
            value = fit[key]
        except (KeyError, TypeError, AttributeError, IndexError):
            value = getattr(fit, key, None)
        if value is None:
            missing.append(key)
        else:
            out[key] = float(value)
    if missing:
        raise ValueError(f"fit is missing keys {missing} (needs {_FIT_KEYS})")
    if not (0 < out["f_lo"] < out["f_hi"]):
        raise ValueError(f"fit needs 0 < f_lo < f_hi, got f_lo={out['f_lo']}, f_hi={out['f_hi']}")
    return out


def _log_interp(f, s, f0):
    return float(10 ** np.interp(np.log10(f0), np.log10(f), np.log10(s)))


def plot_spectrum(f_over_f0, S, fit=None, f_c=None, f_s=None, ax=None, label=None,
                  offset=1.0, color=None):
    """Power spectrum on log-log axes, with the power-law fit and f_c, f_s arrows.

    Parameters
    ----------
    f_over_f0 : array_like, shape (n_f,)
        Frequencies in units of f0. Points with f <= 0 or S <= 0 (the removed
        mean, the DC bin) are not drawn.
    S : array_like, shape (n_f,)
        Power spectrum, arbitrary units.
    fit : dict or granviz.analysis.spectra.AlphaFit, optional
        Power-law fit ``log10 S = intercept + alpha * log10(f / f0)`` between
        ``f_lo`` and ``f_hi`` (units of f0), with keys (or attributes) alpha,
        alpha_err, intercept, f_lo, f_hi. Drawn as a dashed line; alpha +- alpha_err goes
        in the legend.
    f_c, f_s : float, optional
        Cluster and single-particle frequencies (units of f0), marked by
        downward arrows onto the spectrum as in the paper's Fig. 2.
    ax : matplotlib.axes.Axes, optional
        Target; a new figure is made when None.
    label : str, optional
        Legend label of the spectrum.
    offset : float
        Multiplies S and the fit line, to stack several spectra (Fig. 2).
    color : str, optional
        Line colour.

    Returns
    -------
    matplotlib.axes.Axes
    """
    f = np.asarray(f_over_f0, dtype=float)
    s = np.asarray(S, dtype=float)
    if f.ndim != 1:
        raise ValueError(f"f_over_f0 must be 1-D, got shape {f.shape}")
    if s.shape != f.shape:
        raise ValueError(f"S must have the shape of f_over_f0 {f.shape}, got {s.shape}")
    if not (np.isfinite(offset) and offset > 0):
        raise ValueError(f"offset must be a positive number, got {offset!r}")
    fit = _check_fit(fit)
    for name, v in (("f_c", f_c), ("f_s", f_s)):
        if v is not None and not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive frequency (units of f0), got {v!r}")
    ax = _new_axes() if ax is None else ax
    good = np.isfinite(f) & np.isfinite(s) & (f > 0) & (s > 0)
    f, s = f[good], s[good] * offset
    if len(f) == 0:
        raise ValueError("f_over_f0 and S have no point with f > 0 and S > 0 to plot")

    line_label = label
    if fit is not None:
        txt = rf"$\alpha$ = {fit['alpha']:.2f} $\pm$ {fit['alpha_err']:.2f}"
        line_label = txt if label is None else f"{label}: {txt}"
    (line,) = ax.loglog(f, s, lw=0.8, color=color, label=line_label)
    color = line.get_color()
    if fit is not None:
        ff = np.geomspace(fit["f_lo"], fit["f_hi"], 50)
        ax.loglog(ff, offset * 10 ** (fit["intercept"] + fit["alpha"] * np.log10(ff)),
                  ls="--", lw=1.6, color="black", zorder=3)
    for name, v in (("$f_c$", f_c), ("$f_s$", f_s)):
        if v is None or not (f[0] <= v <= f[-1]):
            continue
        y = _log_interp(f, s, v)
        ax.annotate(name, xy=(v, y * 1.6), xytext=(v, y * 12), ha="center",
                    va="bottom", fontsize=9, color=color,
                    arrowprops=dict(arrowstyle="->", color=color, lw=1.2))
    ax.set_xlabel("f / f0")
    ax.set_ylabel("S(f)")
    if line_label is not None:
        ax.legend(loc="lower left", fontsize=8, frameon=False)
    return ax


def three_panel_figure(kymo, t, lz, particle_image, f, S, fit=None, f_c=None, f_s=None,
                       title=None):
    """Kymograph, particle image and spectrum side by side, 1280 x 800 px.

    Parameters
    ----------
    kymo : array_like, shape (n_times, n_z)
        Kymograph (see :func:`plot_kymograph`).
    t : array_like, shape (n_times,)
        Sample times, in a/U0.
    lz : float or array_like, shape (n_z + 1,)
        Cell height or z bin edges, in a.
    particle_image : array_like, shape (H, W, 3) or (H, W, 4), or None
        Rendered particles (e.g. :meth:`granviz.render.particles.ParticleRenderer.render`);
        None leaves the middle panel with a note.
    f, S : array_like, shape (n_f,)
        Spectrum (see :func:`plot_spectrum`); None for both leaves the panel
        with a note (a run too short for a spectrum).
    fit, f_c, f_s
        As in :func:`plot_spectrum`.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        ``fig.axes[:3]`` are the kymograph, image and spectrum axes.
    """
    if particle_image is not None:
        img = np.asarray(particle_image)
        if img.ndim != 3 or img.shape[2] not in (3, 4):
            raise ValueError(
                f"particle_image must have shape (H, W, 3) or (H, W, 4), got {img.shape}")
    fig = Figure(figsize=THREE_PANEL_SIZE, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(1, 3, width_ratios=[2.3, 1.0, 2.3])
    ax_k = fig.add_subplot(gs[0])
    ax_p = fig.add_subplot(gs[1])
    ax_s = fig.add_subplot(gs[2])
    plot_kymograph(kymo, t, lz, ax=ax_k)
    ax_k.set_title("density along z (dark = dense)")
    if particle_image is not None:
        ax_p.imshow(img, interpolation="antialiased")
    else:
        ax_p.text(0.5, 0.5, "no image", ha="center", va="center",
                  transform=ax_p.transAxes)
    ax_p.set_axis_off()
    ax_p.set_title("particles")
    if f is None and S is None:
        ax_s.text(0.5, 0.5, "spectrum: not enough samples yet", ha="center",
                  va="center", transform=ax_s.transAxes)
        ax_s.set_xlabel("f / f0")
    else:
        plot_spectrum(f, S, fit=fit, f_c=f_c, f_s=f_s, ax=ax_s)
    ax_s.set_title("power spectrum")
    if title:
        fig.suptitle(title)
    return fig


def fig1_kymographs(runs, t_max=6000.0, cmap="gray_r"):
    """The paper's Fig. 1: kymographs of several runs side by side.

    Parameters
    ----------
    runs : sequence of (label, kymo, t, lz)
        ``kymo`` (n_times, n_z), ``t`` (n_times,) in a/U0, ``lz`` the cell
        height or z edges in a. The paper shows runs (a), (b), (c).
    t_max : float
        Only samples with t <= t_max are shown (the paper: first 6000 a/U0).
    cmap : str
        Colormap, dark = dense by default.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per run, sharing the z axis.
    """
    runs = list(runs)
    if not runs:
        raise ValueError("runs must contain at least one (label, kymo, t, lz)")
    fig = Figure(figsize=(4.0 * len(runs), 5.0), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(runs), sharey=True, squeeze=False)[0]
    for i, (ax, run) in enumerate(zip(axes, runs)):
        if len(run) != 4:
            raise ValueError(f"runs[{i}] must be (label, kymo, t, lz), got {len(run)} items")
        label, kymo, t, lz = run
        k, tt, z = _check_kymo(kymo, t, lz)
        keep = tt <= t_max
        if not np.any(keep):
            raise ValueError(f"runs[{i}] ({label}) has no sample with t <= t_max = {t_max}")
        plot_kymograph(k[keep], tt[keep], z, ax=ax, cmap=cmap)
        ax.set_title(f"({label})" if len(str(label)) <= 2 else str(label))
        if i:
            ax.set_ylabel("")
    return fig


def fig2_spectra(runs, decade_step=2.0):
    """The paper's Fig. 2: spectra of several runs, offset vertically.

    Parameters
    ----------
    runs : sequence of (label, f, S, fit, f_c, f_s)
        As in :func:`plot_spectrum` (fit, f_c, f_s may be None). The paper
        shows runs (b)-(e), (b) on top.
    decade_step : float
        Run i is multiplied by 10**(-decade_step * i) so that the curves do
        not overlap; the S axis is therefore relative.

    Returns
    -------
    matplotlib.figure.Figure
    """
    runs = list(runs)
    if not runs:
        raise ValueError("runs must contain at least one (label, f, S, fit, f_c, f_s)")
    ax = _new_axes(figsize=(6.4, 6.4))
    colors = ["C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7"]
    for i, run in enumerate(runs):
        if len(run) != 6:
            raise ValueError(f"runs[{i}] must be (label, f, S, fit, f_c, f_s), got {len(run)} items")
        label, f, S, fit, f_c, f_s = run
        plot_spectrum(f, S, fit=fit, f_c=f_c, f_s=f_s, ax=ax, label=f"({label})",
                      offset=10.0 ** (-decade_step * i), color=colors[i % len(colors)])
    ax.set_ylabel("S(f)  (offset per run)")
    ax.legend(loc="lower left", fontsize=8, frameon=False)
    return ax.figure


def figure_to_array(fig):
    """Draw ``fig`` with Agg and return its pixels, shape (H, W, 4), uint8."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba()).copy()


def fig_to_png_bytes(fig, dpi=None):
    """PNG bytes of ``fig`` at its own size (no tight cropping).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    dpi : float, optional
        Dots per inch; default the figure's own, which keeps
        :func:`three_panel_figure` at 1280 x 800 px.

    Returns
    -------
    bytes
    """
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi if dpi is None else dpi)
    return buf.getvalue()


def save_png(fig, path, dpi=None):
    """Write ``fig`` as a PNG file at its own size; returns ``path``."""
    with open(path, "wb") as fh:
        fh.write(fig_to_png_bytes(fig, dpi=dpi))
    return path


def png_to_data_uri(png_bytes):
    """``data:image/png;base64,...`` URI of PNG bytes, for self-contained HTML."""
    if not isinstance(png_bytes, (bytes, bytearray, memoryview)):
        raise ValueError(f"png_bytes must be bytes, got {type(png_bytes).__name__}")
    b = bytes(png_bytes)
    if not b.startswith(b"\x89PNG\r\n\x1a\n"):
        raise ValueError("png_bytes is not a PNG (missing PNG signature)")
    return "data:image/png;base64," + base64.b64encode(b).decode("ascii")
