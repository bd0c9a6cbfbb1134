"""Matplotlib figures: geometry of the output, dark = dense, fit lines, arrows."""

import base64
import io

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure

from granviz.render.figures import (
    fig1_kymographs,
    fig2_spectra,
    fig_to_png_bytes,
    figure_to_array,
    plot_kymograph,
    plot_spectrum,
    png_to_data_uri,
    save_png,
    three_panel_figure,
)

LZ = 80.0
N_Z = 20                      # 20 slabs of height 4 (Ichiki 1995, sec. 3)
FIT = dict(alpha=-1.47, alpha_err=0.03, intercept=2.0, f_lo=8.0, f_hi=350.0)


def banded_kymo(n_t=400, dense_slab=7, value=5.0):
    """Zero density except one dense slab (z in [28, 32) for slab 7)."""
    k = np.zeros((n_t, N_Z))
    k[:, dense_slab] = value
    return k, 0.3 * np.arange(n_t)


def power_law(n=2048, alpha=-1.4, seed=0):
    rng = np.random.default_rng(seed)
    f = np.arange(0, n + 1, dtype=float)          # includes the DC bin f = 0
    s = np.zeros_like(f)
    s[1:] = f[1:] ** alpha * np.exp(rng.normal(0, 0.3, n))
    return f, s


def pixel(fig, rgba, ax, x, y):
    """RGB of the figure pixel under data point (x, y) of ``ax``."""
    px, py = ax.transData.transform((x, y))
    h = rgba.shape[0]
    return rgba[int(round(h - py)), int(round(px)), :3].astype(int)


def axes_region(fig, rgba, ax):
    b = ax.get_window_extent()
    h = rgba.shape[0]
    return rgba[int(h - b.y1) + 2:int(h - b.y0) - 2, int(b.x0) + 2:int(b.x1) - 2, :3]


@pytest.mark.parametrize("edges", ["lz", "nonuniform"])
def test_kymograph_dense_slab_is_dark_and_z_points_up(edges):
    k, t = banded_kymo()
    if edges == "lz":
        z = LZ
        z_mid, z_empty = 30.0, 60.0
    else:
        z = np.concatenate([np.linspace(0, 40, 11), [42, 44, 46, 52, 58, 64, 70, 75, 78, 80]])
        z_mid, z_empty = 0.5 * (z[7] + z[8]), 65.0
    ax = plot_kymograph(k, t, z)
    fig = ax.figure
    rgba = figure_to_array(fig)
    t_mid = t[len(t) // 2]
    dense = pixel(fig, rgba, ax, t_mid, z_mid)
    empty = pixel(fig, rgba, ax, t_mid, z_empty)
    assert dense.max() < 40          # gray_r: vmax -> black
    assert empty.min() > 240         # zero density -> white
    # z is the vertical axis, increasing upwards
    assert ax.get_ylim() == pytest.approx((0.0, 80.0))
    assert ax.transData.transform((t_mid, 70.0))[1] > ax.transData.transform((t_mid, 10.0))[1]
    assert ax.get_xlim()[0] < t[0] and ax.get_xlim()[1] > t[-1]


def test_kymograph_uses_given_axes_and_bad_shapes():
    fig = Figure()
    ax = fig.add_subplot()
    k, t = banded_kymo(50)
    assert plot_kymograph(k, t, LZ, ax=ax) is ax
    with pytest.raises(ValueError, match="kymo"):
        plot_kymograph(np.zeros(10), t, LZ)
    with pytest.raises(ValueError, match="transposed"):
        plot_kymograph(k.T, t, LZ)
    with pytest.raises(ValueError, match="t must"):
        plot_kymograph(k, t[:-1], LZ)
    with pytest.raises(ValueError, match="z_edges_or_lz"):
        plot_kymograph(k, t, np.linspace(0, 80, N_Z))
    with pytest.raises(ValueError, match="z_edges_or_lz"):
        plot_kymograph(k, t, -80.0)


def test_spectrum_log_log_fit_line_legend_and_arrows():
    f, s = power_law()
    ax = plot_spectrum(f, s, fit=FIT, f_c=8.0, f_s=350.0, label="(b)")
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    data_line, fit_line = ax.get_lines()[:2]
    # the DC bin (f = 0, S = 0) is not drawn
    assert data_line.get_xdata()[0] == 1.0
    fx, fy = fit_line.get_xdata(), fit_line.get_ydata()
    assert fx[0] == pytest.approx(8.0) and fx[-1] == pytest.approx(350.0)
    # log10 S = intercept + alpha log10 f at both ends
    np.testing.assert_allclose(np.log10(fy[[0, -1]]),
                               2.0 - 1.47 * np.log10([8.0, 350.0]), rtol=1e-12)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(legend) == 1 and "(b)" in legend[0]
    assert "-1.47" in legend[0] and "0.03" in legend[0]
    arrows = {a.get_text(): a for a in ax.texts}
    assert set(arrows) == {"$f_c$", "$f_s$"}
    assert arrows["$f_c$"].xy[0] == 8.0 and arrows["$f_s$"].xy[0] == 350.0
    # each arrow points down onto the spectrum: tail above head, head just above S
    for name, fv in (("$f_c$", 8.0), ("$f_s$", 350.0)):
        a = arrows[name]
        s_at = 10 ** np.interp(np.log10(fv), np.log10(f[1:]), np.log10(s[1:]))
        assert a.xyann[1] > a.xy[1] > s_at


def test_spectrum_offset_and_bad_input():
    f, s = power_law(256)
    ax = plot_spectrum(f, s, offset=1e-3)
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), s[1:] * 1e-3)
    assert ax.get_legend() is None
    with pytest.raises(ValueError, match="S must"):
        plot_spectrum(f, s[:-1])
    with pytest.raises(ValueError, match="f_over_f0"):
        plot_spectrum(np.c_[f, f], s)
    with pytest.raises(ValueError, match="fit is missing"):
        plot_spectrum(f, s, fit={"alpha": -1.4})
    with pytest.raises(ValueError, match="f_c"):
        plot_spectrum(f, s, f_c=-1.0)


def test_three_panel_png_size_and_panels(tmp_path):
    k, t = banded_kymo(600)
    f, s = power_law(1024)
    image = np.full((900, 260, 3), 255, np.uint8)
    image[100:800, 60:200] = (220, 20, 20)          # a red block to find
    fig = three_panel_figure(k, t, LZ, image, f, s, fit=FIT, f_c=8.0, f_s=350.0,
                             title="run (b)")
    png = fig_to_png_bytes(fig)
    arr = mpimg.imread(io.BytesIO(png))
    assert arr.shape[:2] == (800, 1280)
    path = save_png(fig, tmp_path / "three.png")
    assert mpimg.imread(path).shape[:2] == (800, 1280)

    ax_k, ax_p, ax_s = fig.axes[:3]
    assert len(fig.axes) == 3
    lefts = [a.get_window_extent().x0 for a in (ax_k, ax_p, ax_s)]
    assert lefts == sorted(lefts)                     # side by side, in order
    rgba = figure_to_array(fig)
    for ax in (ax_k, ax_p, ax_s):
        region = axes_region(fig, rgba, ax)
        assert region.std() > 10, ax.get_title()
    red = axes_region(fig, rgba, ax_p).astype(int)
    is_red = (red[..., 0] > 180) & (red[..., 1] < 80) & (red[..., 2] < 80)
    assert is_red.mean() > 0.2
    assert ax_s.get_xscale() == "log"
    assert fig.get_suptitle() == "run (b)"


def test_three_panel_without_image_or_spectrum():
    k, t = banded_kymo(100)
    fig = three_panel_figure(k, t, LZ, None, None, None)
    assert len(fig.axes) == 3
    assert "not enough" in fig.axes[2].texts[0].get_text()
    with pytest.raises(ValueError, match="particle_image"):
        three_panel_figure(k, t, LZ, np.zeros((10, 10)), None, None)


def test_fig1_side_by_side_first_6000():
    t = 0.3 * np.arange(30000)                        # up to t = 9000
    runs = []
    for i, label in enumerate("abc"):
        k = np.zeros((len(t), N_Z))
        k[:, 3 + 5 * i] = 1.0
        runs.append((label, k, t, LZ))
    fig = fig1_kymographs(runs)
    axes = fig.axes
    assert len(axes) == 3
    assert [a.get_title() for a in axes] == ["(a)", "(b)", "(c)"]
    for a in axes:
        assert a.get_xlim()[1] == pytest.approx(6000.0, abs=0.3)
    assert axes[0].get_window_extent().x1 <= axes[1].get_window_extent().x0
    # each run's own dense slab is dark in its own panel
    rgba = figure_to_array(fig)
    for i, a in enumerate(axes):
        z_dense = 4.0 * (3 + 5 * i) + 2.0
        assert pixel(fig, rgba, a, 3000.0, z_dense).max() < 40
        assert pixel(fig, rgba, a, 3000.0, z_dense + 8.0).min() > 240
    with pytest.raises(ValueError, match=r"runs\[0\]"):
        fig1_kymographs([("a", k, t)])


def test_fig2_spectra_are_offset_with_fits_and_arrows():
    runs = []
    for i, label in enumerate("bcde"):
        f, s = power_law(512, seed=i)
        runs.append((label, f, s, FIT if label != "e" else None,
                     8.0 if label != "e" else None, 350.0 if label != "e" else None))
    fig = fig2_spectra(runs, decade_step=2.0)
    (ax,) = fig.axes
    data = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
    fits = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert len(data) == 4 and len(fits) == 3
    for i, ln in enumerate(data):
        np.testing.assert_allclose(ln.get_ydata(), runs[i][2][1:] * 10.0 ** (-2 * i))
    assert sum(t.get_text() == "$f_c$" for t in ax.texts) == 3
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[0].startswith("(b)") and "-1.47" in legend[0]
    assert legend[3] == "(e)"


def test_png_data_uri_round_trip():
    fig = Figure(figsize=(2, 1), dpi=50)
    fig.add_subplot().plot([0, 1], [1, 0])
    png = fig_to_png_bytes(fig)
    uri = png_to_data_uri(png)
    assert uri.startswith("data:image/png;base64,")
    assert base64.b64decode(uri.split(",", 1)[1]) == png
    assert mpimg.imread(io.BytesIO(png)).shape[:2] == (50, 100)
    with pytest.raises(ValueError, match="png_bytes"):
        png_to_data_uri(b"GIF89a")
    with pytest.raises(ValueError, match="png_bytes"):
        png_to_data_uri("not bytes")


def test_spectrum_accepts_fit_object_with_attributes():
    # granviz.analysis.spectra.AlphaFit exposes the fit as attributes (and fit["alpha"])
    from types import SimpleNamespace
    f, s = power_law(256)
    ax = plot_spectrum(f, s, fit=SimpleNamespace(**FIT))
    fit_line = ax.get_lines()[1]
    assert fit_line.get_ydata()[0] == pytest.approx(10 ** (2.0 - 1.47 * np.log10(8.0)))
