"""The two live plots: kymograph and running spectrum.

Each plot is designed as a HoloViews element (an ``hv.Image`` for the
kymograph; an overlay of ``hv.Curve`` and ``hv.Labels`` for the spectrum),
rendered once into a Bokeh figure with :func:`holoviews.render`, and then
updated in place by replacing the data of its Bokeh data sources and the
limits of its ranges. Streaming through a HoloViews ``DynamicMap`` would
rebuild the element and re-run HoloViews' plotting pipeline on every
update (tens of ms per update and plot, most of it holding
the GIL the simulation thread needs); a data-source update costs about a
millisecond.

The figures draw on a 2-D canvas, not WebGL (HoloViews' default): without
a GPU (headless servers, ``--disable-gpu``) WebGL falls back to a software
rasteriser that costs the browser far more CPU for these small plots.

Call :meth:`update` only on the thread of the Bokeh document the figure
belongs to (the session's periodic callback).
"""

from __future__ import annotations

import math

import numpy as np

import holoviews as hv

__all__ = ["KymographPlot", "SpectrumPlot"]

hv.extension("bokeh", logo=False)

_NO_TOOLS = dict(toolbar=None, default_tools=[], tools=[])


def _setter(renderer):
    """A function (x, y[, text]) -> None replacing the renderer's data.

    The column names are the glyph's own field names (HoloViews names them
    after the element's dimensions).
    """
    g, src = renderer.glyph, renderer.data_source
    xf, yf, tf = g.x, g.y, getattr(g, "text", None)

    def set_(x, y, text=None):
        d = {xf: np.asarray(x, float), yf: np.asarray(y, float)}
        if tf is not None:
            d[tf] = list(text if text is not None else [""] * len(d[xf]))
        src.data = d

    return set_


class KymographPlot:
    """Density along z (vertical) against time (horizontal), dark = dense.

    Parameters
    ----------
    lz : float
        Cell height, a.
    n_bins : int
        Bins along z.
    width, height : int
        Plot size, px.
    css_classes : list of str
        CSS classes of the figure (tests find it by them).
    """

    def __init__(self, lz=80.0, n_bins=80, width=370, height=560, css_classes=()):
        el = hv.Image(np.zeros((n_bins, 2)), bounds=(0, 0, 1, lz), kdims=["t", "z"],
                      vdims=["density"]).opts(
            cmap="gray_r", colorbar=True, clim=(0.0, 1.0), width=width, height=height,
            xlabel="time t (a/U0)", ylabel="z (a)", clabel="sphere volume per bin",
            title="density along z (dark = dense)", **_NO_TOOLS)
        self.figure = hv.render(el, backend="bokeh")
        self.figure.output_backend = "canvas"  # see module docstring
        self.figure.css_classes = list(css_classes)
        # past t = 10**4 the default five or six time labels of five digits
        # and more run together in the 210 px wide frame: ask for four and
        # let Bokeh drop any that would still overlap
        from bokeh.models import NoOverlap
        for axis in self.figure.xaxis:
            axis.ticker.desired_num_ticks = 4
            axis.major_label_policy = NoOverlap()
        self._renderer = self.figure.renderers[0]
        self._source = self._renderer.data_source
        self._cmap = self._renderer.glyph.color_mapper
        self.n_updates = 0

    def update(self, t, kymo, lz, vmax):
        """Show samples at times ``t`` (T,), a/U0, with rows ``kymo`` (T, n_bins).

        ``vmax`` is the density drawn black. Times must be evenly spaced.
        """
        t = np.asarray(t, dtype=float)
        k = np.asarray(kymo)
        if len(t) == 0:
            return
        dt = (t[-1] - t[0]) / (len(t) - 1) if len(t) > 1 else 0.3
        x0, x1 = t[0] - 0.5 * dt, t[-1] + 0.5 * dt
        # Bokeh's image row 0 is at the bottom: z bin 0 first
        img = np.ascontiguousarray(k.T, dtype=np.float32)
        self._source.data = {"image": [img], "x": [x0], "y": [0.0], "dw": [x1 - x0],
                             "dh": [float(lz)]}
        self.figure.x_range.update(start=x0, end=x1)
        if self.figure.y_range.end != lz:
            self.figure.y_range.update(start=0.0, end=float(lz))
        if self._cmap.high != vmax:
            self._cmap.update(low=0.0, high=float(vmax))
        self.n_updates += 1


class SpectrumPlot:
    """Log-log slab-averaged spectrum with fit line, f_c, f_s and alpha.

    Parameters
    ----------
    width, height : int
        Plot size, px.
    css_classes : list of str
        CSS classes of the figure.
    """

    def __init__(self, width=330, height=560, css_classes=()):
        f = np.array([1.0, 100.0])
        el = (hv.Curve((f, [1.0, 1.0]), "f / f0", "S").opts(
                  logx=True, logy=True, width=width, height=height, color="#1f77b4",
                  line_width=1.2, xlabel="f / f0", ylabel="S(f), slab average",
                  title="spectrum of slab densities", **_NO_TOOLS)
              * hv.Curve((f, [np.nan, np.nan]), "f / f0", "S").opts(
                  color="black", line_dash="dashed", line_width=2)
              * hv.Curve((f, [np.nan, np.nan]), "f / f0", "S").opts(
                  color="#d62728", line_width=1.5)
              * hv.Labels(([3.0, 3.0], [1.0, 1.0], ["", ""]), ["f / f0", "S"], "text").opts(
                  text_font_size="11pt", text_color="#222222", text_baseline="bottom")
              * hv.Labels(([3.0], [1.0], [""]), ["f / f0", "S"], "text").opts(
                  text_font_size="12pt", text_color="#111111", text_baseline="bottom",
                  text_align="left"))
        self.figure = hv.render(el, backend="bokeh")
        self.figure.output_backend = "canvas"
        self.figure.css_classes = list(css_classes)
        r = self.figure.renderers
        self._spec, self._fit, self._marks, self._labels, self._head = (
            _setter(x) for x in r[:5])
        self.n_updates = 0
        self.show_note("waiting for samples")

    def show_note(self, note):
        """No spectrum yet: an empty plot that says why."""
        nan2 = [np.nan, np.nan]
        self._spec([1.0, 100.0], nan2)
        self._fit([1.0, 100.0], nan2)
        self._marks([np.nan], [np.nan])
        self._labels([np.nan], [np.nan], [""])
        self._head([1.2], [1.0], [_wrap(note, 30)])
        self.figure.x_range.update(start=1.0, end=100.0)
        self.figure.y_range.update(start=0.1, end=10.0)
        self.figure.title.text = "spectrum of slab densities"

    def update(self, res):
        """Draw a :func:`app.analysis.live_analysis` result."""
        if res is None or res.get("S") is None:
            self.show_note("waiting for samples" if res is None else res["note"])
            return
        f, S = np.asarray(res["f_over_f0"], float), np.asarray(res["S"], float)
        good = S > 0
        f, S = f[good], S[good]
        if len(f) < 2:
            self.show_note("spectrum is zero (no density fluctuations)")
            return
        self._spec(f, S)
        fit = res.get("fit")
        if fit is not None:
            ff = np.geomspace(fit.f_lo, fit.f_hi, 30)
            self._fit(ff, 10 ** (fit.intercept + fit.alpha * np.log10(ff)))
        else:
            self._fit([f[0], f[-1]], [np.nan, np.nan])
        lo, hi = float(S.min()), float(S.max())
        mx, my, lx, ly, lt = [], [], [], [], []
        for name, v in (("f_c", res["f_c_over_f0"]), ("f_s", res["f_s_over_f0"])):
            if v is not None and math.isfinite(v) and f[0] <= v <= f[-1]:
                mx += [v, v, np.nan]
                my += [lo, hi, np.nan]
                lx.append(v)
                ly.append(hi)
                lt.append(name)
        self._marks(mx or [np.nan], my or [np.nan])
        self._labels(lx or [np.nan], ly or [np.nan], lt or [""])
        if math.isfinite(res["alpha"]):
            head = f"α = {res['alpha']:.2f} ± {res['alpha_err']:.2f}"
        else:
            head = _wrap(res["note"] or "alpha: not yet", 36)
        self._head([f[0] * 1.3], [lo * 1.5], [head])
        self.figure.x_range.update(start=f[0] / 1.3, end=f[-1] * 1.3)
        self.figure.y_range.update(start=lo / 3.0, end=hi * 6.0)
        # short enough for the frame at five-digit sample counts
        self.figure.title.text = f"spectrum, {res['n_used']} samples"
        self.n_updates += 1


def _wrap(text, width):
    words, lines, cur = str(text).split(), [], ""
    for w in words:
        if cur and len(cur) + 1 + len(w) > width:
            lines.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}".strip()
    if cur:
        lines.append(cur)
    return "\n".join(lines)
