"""The phase-diagram panel: a sweep's St' x N cells, and a click runs a cell live.

The diagram comes from a sweep summary (``summary.json`` of ``granviz
sweep``, or the ``phase_diagram.json`` it puts into the repository's
``assets``; :func:`granviz.studies.sweep.load_summary` reads every schema
version). ``granviz serve`` shows ``assets/phase_diagram.json`` of the
repository by default (:func:`default_phase_diagram`) and another file with
``--phase-diagram FILE``.

One cell per (St', N): its colour is the quantity chosen above the plot
(V_c / V-bar, alpha or the largest-cluster fraction, mean over seeds), its
text that mean ± the standard error, and hovering shows all three. A click
selects the cell (a Bokeh TapTool); the selection's Python callback, on the
tab's own thread, clears the selection (so the next click on any cell is a
change again) and hands St' and N to the dashboard, which sets the sliders
and restarts the run as they would (:meth:`app.dashboard.Dashboard.run_phase_cell`).
A cell the sliders cannot show (St' off their grid, N beyond the N slider)
is refused with a note under the plot (:func:`slider_cell`).

The figure is plain Bokeh, built once and changed in place like
:mod:`app.plots` (a categorical heat map with a tap selection has no need
of HoloViews' pipeline), and drawn on a 2-D canvas.
"""

from __future__ import annotations

import math
import os

import numpy as np

import panel as pn

from .choices import ST_GRID, st_label
from .widgets import html_escape

__all__ = ["PHASE_QUANTITIES", "PhaseDiagramPlot", "PhasePanel", "default_phase_diagram",
           "slider_cell", "load_phase_diagram"]

#: Colour menu: label -> summary quantity, the default first.
PHASE_QUANTITIES = {"V_c / V-bar": "V_c_over_V_bar", "alpha": "alpha",
                    "largest cluster": "largest_cluster_fraction"}
#: Fixed colour limits of a quantity (others: the range of their values).
_LIMITS = {"largest_cluster_fraction": (0.0, 1.0)}
#: Digits of a quantity in the cells and the hover.
_DIGITS = {"V_c_over_V_bar": 2, "alpha": 2, "largest_cluster_fraction": 2}
_NAN_COLOUR = "#cccccc"


def default_phase_diagram():
    """The repository's ``assets/phase_diagram.json``, or None when it has none.

    The repository is the one this package was installed from (an
    editable install or a source checkout); an installed wheel has none.
    """
    here = os.path.dirname(os.path.abspath(__file__))
    path = os.path.join(os.path.dirname(here), "assets", "phase_diagram.json")
    return path if os.path.isfile(path) else None


def load_phase_diagram(path):
    """``(summary, None)`` for a readable sweep summary at ``path``, else ``(None, note)``.

    ``note`` is one line: no file given, or why the file cannot be shown.
    """
    from granviz.studies.sweep import load_summary

    if path is None:
        return None, ("No phase diagram: no assets/phase_diagram.json "
                      "(granviz serve --phase-diagram FILE picks a sweep's summary).")
    try:
        summary = load_summary(path)
    except ValueError as exc:
        return None, f"No phase diagram: {exc}"
    if not summary["cells"]:
        return None, f"No phase diagram: {os.path.basename(os.fspath(path))} has no cells."
    return summary, None


def slider_cell(st, n, n_range):
    """The St' slider's entry and the N of a diagram cell, or a note why not.

    Parameters
    ----------
    st : float
        The cell's St' (``inf`` allowed).
    n : int
        The cell's N.
    n_range : (int, int)
        Smallest and largest N of the N slider in the sweep's cell.

    Returns
    -------
    (float, int, None) or (None, None, str)
        The :data:`app.choices.ST_GRID` entry equal to ``st`` (within a
        relative 1e-9; inf is the slider's inf) and ``n``; or a one-line
        note: St' is not on the slider, or N outside its range.
    """
    st = float(st)
    choice = next((g for g in ST_GRID if g == st or (math.isfinite(g) and math.isfinite(st)
                                                      and math.isclose(g, st, rel_tol=1e-9))),
                  None)
    lo, hi = int(n_range[0]), int(n_range[1])
    if choice is None:
        finite = [g for g in ST_GRID if math.isfinite(g)]
        return None, None, (f"St' = {st:g} is not on the St' slider (0, {finite[1]:g} .. "
                            f"{finite[-1]:g} on a 1-2-5 grid, inf): not started")
    if not lo <= int(n) <= hi:
        return None, None, (f"N = {int(n)} is outside the N slider's {lo}..{hi} in this "
                            f"cell: not started")
    return choice, int(n), None


def _g(x):
    return f"{x:g}" if isinstance(x, (int, float)) else "?"


def _stat_text(stat, digits, sep=" ± "):
    m, e = stat["mean"], stat["err"]
    if not math.isfinite(m):
        return "n/a"
    s = f"{m:.{digits}f}"
    return s + (f"{sep}{e:.{digits}f}" if math.isfinite(e) else "")


class PhaseDiagramPlot:
    """The St' x N heat map of a sweep summary, coloured by one quantity.

    Parameters
    ----------
    summary : dict
        :func:`granviz.studies.sweep.load_summary` result (normalised).
    on_pick : callable
        ``on_pick(st, n)`` with the clicked cell's St' (float) and N (int),
        on the Bokeh document's thread.
    quantity : str
        A value of :data:`PHASE_QUANTITIES` to colour by first.
    css_classes : list of str
        CSS classes of the figure.

    Attributes
    ----------
    figure : bokeh.plotting.figure
    source : bokeh.models.ColumnDataSource
        One row per cell: ``st_label``, ``n_label``, ``value`` (the colour
        quantity's mean, NaN grey), ``text`` (mean ± error), and per
        quantity ``<q>_text`` for the hover.
    cells : list of dict
        The summary's cells, in the rows' order.
    """

    def __init__(self, summary, on_pick, quantity="V_c_over_V_bar", css_classes=()):
        from bokeh.models import (ColorBar, ColumnDataSource, FactorRange, HoverTool,
                                  LinearColorMapper, TapTool)
        from bokeh.palettes import Cividis256, Magma256, Viridis256
        from bokeh.plotting import figure

        self.on_pick = on_pick
        self.cells = list(summary["cells"])
        st_axis = [st_label(s).replace("∞", "inf") for s in summary["st_values"]]
        n_axis = [str(n) for n in summary["n_values"]]
        self._palettes = {"V_c_over_V_bar": Magma256, "alpha": Viridis256,
                          "largest_cluster_fraction": Cividis256}
        data = {"st_label": [st_label(c["st"]).replace("∞", "inf") for c in self.cells],
                "n_label": [str(c["n"]) for c in self.cells],
                "n_seeds": [int(c["n_seeds"]) for c in self.cells]}
        for q in PHASE_QUANTITIES.values():
            data[f"{q}_text"] = [_stat_text(c[q], _DIGITS[q]) for c in self.cells]
        data["value"] = [math.nan] * len(self.cells)
        data["text"] = [""] * len(self.cells)
        data["text_colour"] = ["black"] * len(self.cells)
        self.source = ColumnDataSource(data)
        width = int(np.clip(150 + 62 * len(st_axis), 380, 760))
        height = int(np.clip(130 + 46 * len(n_axis), 280, 600))
        fig = figure(x_range=FactorRange(*st_axis), y_range=FactorRange(*n_axis),
                     width=width, height=height, tools="", toolbar_location=None,
                     x_axis_label="St'", y_axis_label="N (spheres)",
                     output_backend="canvas", css_classes=list(css_classes))
        self.mapper = LinearColorMapper(palette=Magma256, low=0.0, high=1.0,
                                        nan_color=_NAN_COLOUR)
        rect = fig.rect("st_label", "n_label", 1.0, 1.0, source=self.source,
                        fill_color={"field": "value", "transform": self.mapper},
                        line_color="white", line_width=1.5,
                        # a click selects the cell only to report it: no dimming
                        nonselection_fill_alpha=1.0, nonselection_line_alpha=1.0)
        fig.text("st_label", "n_label", text="text", source=self.source,
                 text_align="center", text_baseline="middle", text_font_size="10px",
                 text_color="text_colour")
        fig.add_tools(TapTool(renderers=[rect]),
                      HoverTool(renderers=[rect], tooltips=[
                          ("St'", "@st_label"), ("N", "@n_label"), ("seeds", "@n_seeds"),
                          ("V_c / V-bar", "@V_c_over_V_bar_text"),
                          ("alpha", "@alpha_text"),
                          ("largest cluster", "@largest_cluster_fraction_text")]))
        fig.grid.grid_line_color = None
        fig.axis.major_tick_line_color = None
        fig.axis.axis_line_color = None
        self.colorbar = ColorBar(color_mapper=self.mapper, width=10, padding=4,
                                 major_label_text_font_size="10px")
        fig.add_layout(self.colorbar, "right")
        self.figure = fig
        self._renderer = rect
        self.quantity = None
        self.set_quantity(quantity)
        self.source.selected.on_change("indices", self._on_select)
        self.n_picks = 0

    def set_quantity(self, q):
        """Colour by ``q`` (a value of :data:`PHASE_QUANTITIES`) and write it in the cells."""
        if q not in PHASE_QUANTITIES.values():
            raise ValueError(f"quantity must be one of {list(PHASE_QUANTITIES.values())}, "
                             f"got {q!r}")
        vals = np.array([c[q]["mean"] for c in self.cells], float)
        finite = vals[np.isfinite(vals)]
        lo, hi = _LIMITS.get(q) or ((float(finite.min()), float(finite.max()))
                                    if finite.size else (0.0, 1.0))
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5  # one value: a visible range around it
        palette = self._palettes[q]
        texts = [_stat_text(c[q], _DIGITS[q], sep="\n± ") for c in self.cells]
        colours = []
        for v in vals:
            if not math.isfinite(v):
                colours.append("black")
                continue
            k = int(np.clip((v - lo) / (hi - lo) * (len(palette) - 1), 0, len(palette) - 1))
            r, g, b = (int(palette[k][i:i + 2], 16) for i in (1, 3, 5))
            colours.append("black" if 0.299 * r + 0.587 * g + 0.114 * b > 128 else "white")
        self.mapper.update(palette=palette, low=lo, high=hi)
        self.source.patch({"value": [(slice(len(vals)), vals.tolist())],
                           "text": [(slice(len(vals)), texts)],
                           "text_colour": [(slice(len(vals)), colours)]})
        label = next(k for k, v in PHASE_QUANTITIES.items() if v == q)
        self.figure.title.text = f"{label}, mean ± error over seeds"
        self.quantity = q

    def _on_select(self, attr, old, new):
        if not new:
            return
        c = self.cells[int(new[0])]
        self.n_picks += 1
        # cleared at once, so that a second click on the same cell is a change too
        self.source.selected.indices = []
        self.on_pick(float(c["st"]), int(c["n"]))


class PhasePanel:
    """The phase-diagram panel of one tab: heading, colour menu, plot and a note line.

    Parameters
    ----------
    path : str or None
        The sweep summary to show (None: no diagram; the panel says so).
    on_pick : callable
        ``on_pick(st, n)``, see :class:`PhaseDiagramPlot`.

    Attributes
    ----------
    pane : panel.layout.Column
        What the page lays out.
    plot : PhaseDiagramPlot or None
    summary : dict or None
    quantity : panel.widgets.RadioButtonGroup or None
        The colour menu (labels of :data:`PHASE_QUANTITIES`).
    note : panel.pane.HTML
        One line under the plot: what a click did not do, and why.
    """

    def __init__(self, path, on_pick):
        self.summary, missing = load_phase_diagram(path)
        self.note = pn.pane.HTML("", css_classes=["gv-phase-note"], margin=(0, 5),
                                 styles={"font-size": "13px", "color": "#b26a00"},
                                 sizing_mode="stretch_width")
        head = pn.pane.HTML("<b>Phase diagram</b>", margin=(0, 5),
                            styles={"font-size": "14px"})
        if self.summary is None:
            self.plot = None
            self.quantity = None
            self.note.object = html_escape(missing)
            self.note.styles = {"font-size": "13px", "color": "#555"}
            self.pane = pn.Column(head, self.note, css_classes=["gv-phase"], width=380)
            return
        self.plot = PhaseDiagramPlot(self.summary, on_pick, css_classes=["gv-phase-plot"])
        self.quantity = pn.widgets.RadioButtonGroup(
            options=list(PHASE_QUANTITIES), value=next(iter(PHASE_QUANTITIES)),
            color="primary", css_classes=["gv-phase-quantity"], margin=(0, 5))
        self.quantity.param.watch(lambda e: self.plot.set_quantity(PHASE_QUANTITIES[e.new]),
                                  "value")
        s = self.summary.get("settings") or {}
        src = html_escape(os.path.basename(os.fspath(path)))
        about = pn.pane.HTML(
            f"{src}: hydro {s.get('hydro', '?')}, t_end {_g(s.get('t_end'))} a/U0, "
            f"{s.get('seeds', '?')} seed(s) a cell. Click a cell to run it live.",
            margin=(0, 5),
            styles={"font-size": "12px", "color": "#555"})
        self.pane = pn.Column(head, about, self.quantity,
                              pn.pane.Bokeh(self.plot.figure, sizing_mode="fixed"),
                              self.note, css_classes=["gv-phase"],
                              width=self.plot.figure.width + 10)

    @property
    def box(self):
        """The sweep's cell (Lx, Ly, Lz), a (its settings', else SimParams' default)."""
        from sim import SimParams

        box = (self.summary or {}).get("settings", {}).get("box")
        return tuple(float(b) for b in (box or SimParams().box))

    def show_note(self, text):
        """Set the note line under the plot ('' clears it)."""
        text = html_escape(text)
        if self.note.object != text:
            self.note.object = text
