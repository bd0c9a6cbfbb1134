"""The dashboard's widgets, panels and page layout (Panel objects, no behaviour).

:class:`Controls` holds the sidebar's inputs and the replay bar;
:class:`Panels` the readouts line, the message bar and the three panels
(kymograph, particles, spectrum); :func:`build_template` lays them out in a
Fast list template, with the phase-diagram panel (:mod:`app.phase`) after
them. What happens when a widget changes is wired by
:class:`app.dashboard.Dashboard`.

The two panels that change on every refresh (readouts, particle image) are
bare HTML models (Panel's, set directly): setting their text costs the
server a small fraction of what a Panel HTML/PNG pane's parameter machinery
does, and in the browser their view only replaces its innerHTML, where
a Bokeh ``Div`` re-renders and lays out the whole document, plots included,
on every change.

The layout fits windows from 1024 px wide: the readouts wrap into a second
line and push the panels down (never over them), and the three panels wrap
when the main area is narrower than the ~950 px they need side by side
(tested in headless Chromium at 1024 x 768, 1280 x 800 and 1920 x 1080).
"""

from __future__ import annotations

import base64
import math
import time as _time

import numpy as np

import panel as pn
from panel.models import HTML as _HTMLModel

from .choices import (CONTACT_CHOICES, RESTITUTION_CHOICES, SPEEDS, ST_GRID, WINDOWS,
                      hydro_options, n_max, nearest_st, preset_labels, preset_of,
                      settings_label, st_label)
from .plots import KymographPlot, SpectrumPlot
from .rendering import encode_png

__all__ = ["TITLE", "Controls", "Panels", "MessageBar", "build_template", "local_fast_design",
           "readouts_html", "particles_html", "html_escape"]

TITLE = "granviz: density waves in granular pipe flow (Ichiki 1995)"

PLOT_HEIGHT = 600
KYMO_WIDTH = 370
#: Particle image, px (width, height).
PARTICLE_SIZE = (200, PLOT_HEIGHT - 24)
#: Widest particle image, px: a long pipe's columns side by side
#: (:func:`granviz.render.particles.picture_size`; 229 px at Lz = 1280).
#: The three panels then still fit side by side at 1280 px.
PARTICLE_MAX_WIDTH = 240
SPECTRUM_WIDTH = 340
SIDEBAR_WIDTH = 280

_DESIGN = None


def local_fast_design():
    """Panel's Fast design without its Google Fonts style sheet.

    The subclass keeps every other resource of :class:`panel.theme.Fast`;
    its own JS module is named by its bundled path (a relative name would be
    looked up under the subclass's name and not found).
    """
    global _DESIGN
    if _DESIGN is None:
        from panel.io.resources import CDN_DIST
        from panel.theme import Fast

        res = {k: v for k, v in Fast._resources.items() if k != "font"}
        mods = dict(res.get("js_modules", {}))
        if "fast-design" in mods and "//" not in mods["fast-design"]:
            mods["fast-design"] = f"{CDN_DIST}bundled/fast/{mods['fast-design']}"
        res["js_modules"] = mods
        _DESIGN = type("LocalFast", (Fast,), {"_resources": res,
                                              "__doc__": "Fast design, no web fonts."})
    return _DESIGN


class Controls:
    """The sidebar's inputs and the replay bar's controls of one tab.

    Parameters
    ----------
    params : sim.SimParams
        The first run (sets St', N, wall, seed, restitution, the N slider's
        range and the preset shown).
    view : app.choices.ViewChoices
        The hydrodynamics entry, speed limit, colouring and window.
    download_fn : callable
        ``FileDownload`` callback: returns the run file to download.

    Attributes
    ----------
    speeds : dict
        Speed-limit label -> a/U0 per s of the speed menu (the URL's own
        limit added when it is none of :data:`app.choices.SPEEDS`).
    """

    def __init__(self, params, view, download_fn):
        w = pn.widgets
        labels = preset_labels()
        self.preset = w.Select(label="Preset (Table I, long pipes)", options=list(labels),
                               value=preset_of(params.st, params.n, params.box))
        self.st = w.DiscreteSlider(label="St' (live)", options={st_label(s): s for s in ST_GRID},
                                   value=nearest_st(params.st), css_classes=["gv-st-slider"])
        self.n = w.IntSlider(label="N spheres (restarts)", start=1,
                             end=max(n_max(params.box), params.n), value=params.n,
                             css_classes=["gv-n-slider"])
        levels = hydro_options()
        choice = view.hydro_choice if view.hydro_choice in levels else params.hydro
        self.hydro = w.Select(label="Hydrodynamics (restarts)", options=levels,
                              value=choice if choice in levels else levels[-1])
        self.wall = w.Checkbox(label="wall of fixed spheres (restarts)", value=params.wall)
        self.contact = w.Select(label="Contacts (restarts)", options=list(CONTACT_CHOICES),
                                value=next(k for k, v in CONTACT_CHOICES.items()
                                           if v == params.contact))
        self.seed = w.IntInput(label="seed (restarts)", value=params.seed, start=0, step=1)
        self.pause = w.Button(label="Pause", color="primary", css_classes=["gv-pause"])
        self.reset = w.Button(label="Reset", color="default", css_classes=["gv-reset"])
        self.color = w.RadioButtonGroup(label="colour spheres by", options=["speed", "density"],
                                        value=view.color, color="primary")
        win_label = next((k for k, v in WINDOWS.items() if v == view.window), "1000 a/U0")
        self.window = w.Select(label="Kymograph window", options=list(WINDOWS), value=win_label)
        self.speeds = dict(SPEEDS)
        sp_label = next((k for k, v in SPEEDS.items() if v == view.speed), None)
        if sp_label is None:
            sp_label = f"{view.speed:g} a/U0 per s"
            self.speeds[sp_label] = view.speed
        self.speed = w.Select(label="Speed limit", options=list(self.speeds), value=sp_label)

        stamp = _time.strftime("%Y%m%d-%H%M%S")
        self.save_path = w.TextInput(label="Run file on the server",
                                     value=f"granviz-run-{stamp}.h5", css_classes=["gv-save-path"])
        self.overwrite = w.Checkbox(label="overwrite", value=False)
        self.save = w.Button(label="Save run file", css_classes=["gv-save"])
        self.download = w.FileDownload(callback=download_fn, filename="granviz-run.h5",
                                       label="Download run file", color="default",
                                       css_classes=["gv-download"])
        self.open_path = w.TextInput(label="Open run file (path on the server)",
                                     placeholder="run.h5", css_classes=["gv-open-path"])
        self.open = w.Button(label="Open and replay", css_classes=["gv-open"])
        self.upload = w.FileInput(accept=".h5,.hdf5", multiple=False, css_classes=["gv-upload"])
        self.replay_t = w.FloatSlider(label="Replay time (a/U0)", start=0.0, end=1.0, step=1.5,
                                      value=0.0, css_classes=["gv-replay-t"],
                                      sizing_mode="stretch_width", margin=(0, 15))
        self.play = w.Toggle(label="▶ play", value=False, width=80, margin=(12, 5))
        self.live = w.Button(label="Back to live", color="warning", width=110,
                             margin=(12, 5), css_classes=["gv-live"])
        self.replay_label = pn.pane.HTML("", width=300, margin=(0, 5),
                                         styles={"font-size": "13px"})
        # full-width inputs: at their default 300 px they overflow the
        # 280 px sidebar and are cut at its edge
        for wd in (self.preset, self.st, self.n, self.hydro, self.contact, self.seed,
                   self.speed, self.window, self.save_path, self.open_path, self.upload):
            wd.sizing_mode = "stretch_width"
            wd.width = None

        # the contact rule of the collisions (SimParams.restitution)
        self.restitution = w.Select(label="Restitution (restarts)", options=RESTITUTION_CHOICES,
                                    value=params.restitution, sizing_mode="stretch_width",
                                    width=None, css_classes=["gv-restitution"])


class Panels:
    """Readouts, message bar and the three panels of one tab.

    Parameters
    ----------
    lz : float
        Cell height of the first run, a.
    """

    def __init__(self, lz):
        self.kymo_plot = KymographPlot(lz, width=KYMO_WIDTH, height=PLOT_HEIGHT,
                                       css_classes=["gv-kymo"])
        self.spectrum_plot = SpectrumPlot(width=SPECTRUM_WIDTH, height=PLOT_HEIGHT,
                                          css_classes=["gv-spectrum"])
        self.kymo = pn.pane.Bokeh(self.kymo_plot.figure, sizing_mode="fixed")
        self.spectrum = pn.pane.Bokeh(self.spectrum_plot.figure, sizing_mode="fixed")
        w, h = PARTICLE_SIZE
        self.blank_png = encode_png(np.full((h, w, 3), 255, np.uint8))
        self.particles_model = html_model(particles_html(self.blank_png), width=w,
                                          height=h + 24, css_classes=["gv-particles"])
        # no fixed height: where the readouts wrap into a second line (narrow
        # windows, long settings labels) the panels below move down instead
        # of being overlapped
        self.readouts_model = html_model("", sizing_mode="stretch_width",
                                         min_height=30, css_classes=["gv-readouts"])
        self.particles = pn.pane.Bokeh(self.particles_model, sizing_mode="fixed", margin=(0, 5))
        self.readouts = pn.pane.Bokeh(self.readouts_model, sizing_mode="stretch_width",
                                      margin=(0, 5))
        self.messages = MessageBar()
        self.alert = self.messages.pane
        self.phase = None  # the phase-diagram panel's layout, set by the dashboard
        self._readouts = None

    def show_readouts(self, html):
        """Set the readouts line (only when it changed)."""
        if html != self._readouts:
            self.readouts_model.text = html_text(html)
            self._readouts = html

    def show_particles(self, png, t, size=None):
        """Show a particle image (PNG bytes) of time ``t``, a/U0, ``size`` (w, h) px.

        The panel takes the image's width (a long pipe's columns are wider
        than :data:`PARTICLE_SIZE`).
        """
        w = PARTICLE_SIZE[0] if size is None else int(size[0])
        if self.particles_model.width != w:
            self.particles_model.width = w
        self.particles_model.text = html_text(particles_html(png, t, size))


class MessageBar:
    """The message bar above the panels: messages by key, the worst kind shown.

    A message replaces the one of the same key (default: its text); one with
    a ``timeout`` disappears after that many seconds (at the next
    :meth:`render`). Kinds, worst first: danger, warning, success, info.
    """

    _ORDER = {"danger": 0, "warning": 1, "success": 2, "info": 3}

    def __init__(self):
        self.pane = pn.pane.Alert("", alert_type="info", visible=False,
                                  css_classes=["gv-alert"], sizing_mode="stretch_width",
                                  margin=(0, 5))
        self._alerts = {}

    def show(self, text, kind="info", key=None, timeout=None):
        self._alerts[key or text] = (kind, text,
                                     None if timeout is None else _time.monotonic() + timeout)
        self.render()

    def clear(self, key):
        if key in self._alerts:
            del self._alerts[key]
            self.render()

    def render(self):
        """Drop expired messages and show the rest (hide the bar when none is left)."""
        alerts = self._alerts
        now = _time.monotonic()
        for k in [k for k, (_, _, until) in alerts.items() if until is not None and until < now]:
            del alerts[k]
        if not alerts:
            if self.pane.visible:
                self.pane.visible = False
            return
        items = sorted(alerts.values(), key=lambda a: self._ORDER.get(a[0], 9))
        kind = items[0][0]
        text = "<br>".join(html_escape(t) for _, t, _ in items)
        if self.pane.object != text or self.pane.alert_type != kind:
            self.pane.param.update(object=text, alert_type=kind)
        self.pane.visible = True

    @property
    def text(self):
        """The text of the bar ('' when hidden)."""
        return self.pane.object if self.pane.visible else ""


def build_template(controls, panels):
    """The page: sidebar of ``controls``, the replay bar and ``panels``.

    Returns
    -------
    (template, replay_bar)
        The Fast list template and the replay bar (shown only while
        replaying).
    """
    c = controls
    sim_box = pn.Column(
        pn.pane.Markdown("#### Simulation", margin=(0, 5)),
        c.preset, c.st, c.n, c.hydro, c.contact, c.wall, c.seed, c.speed,
        pn.Row(c.pause, c.reset),
        sizing_mode="stretch_width")
    view_box = pn.Column(pn.pane.Markdown("#### View", margin=(0, 5)),
                         c.color, c.window, sizing_mode="stretch_width")
    file_box = pn.Column(
        pn.pane.Markdown("#### Run files", margin=(0, 5)),
        c.save_path, pn.Row(c.save, c.overwrite), c.download,
        c.open_path, c.open, c.upload, sizing_mode="stretch_width")
    # the restitution menu after the seed: it restarts the run like them
    sim_box.insert(sim_box.objects.index(c.seed) + 1, c.restitution)
    replay_bar = pn.Row(c.replay_label, c.replay_t, c.play, c.live, visible=False,
                        sizing_mode="stretch_width", css_classes=["gv-replay-bar"])
    main = pn.Column(
        panels.alert, replay_bar, panels.readouts,
        # the panels need ~950 px side by side: narrower, the spectrum
        # wraps below the others instead of running off the page (and the
        # phase diagram, after them, wraps below unless the window is wide)
        pn.FlexBox(*[x for x in (panels.kymo, panels.particles, panels.spectrum, panels.phase)
                     if x is not None], flex_wrap="wrap", sizing_mode="stretch_width"),
        sizing_mode="stretch_width")
    template = pn.template.FastListTemplate(
        title=TITLE, sidebar=[sim_box, view_box, file_box], main=[main],
        design=local_fast_design(), sidebar_width=SIDEBAR_WIDTH, theme_toggle=False,
        header_background="#1f4e79", accent_base_color="#1f4e79",
        main_layout=None, busy_indicator=None)  # 5 Hz updates keep it spinning
    return template, replay_bar


_STATUS_COLOURS = {"running": "#2e7d32", "paused": "#b26a00", "error": "#c62828",
                   "replay": "#1f4e79"}


def _fmt(x, fmt="{:.3f}", none="–"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return fmt.format(x)


def readouts_html(t=0.0, rate="–", st=float("nan"), n="", params=None, analysis=None,
                  status="starting", cap_hits=0, cap_unit="steps"):
    """The readouts line: time, speed, St', N, hydrodynamics, V-bar, V_c, alpha,
    event-cap hits, status.

    Parameters
    ----------
    t : float
        Simulated time, a/U0.
    rate : str
        Steps per second, formatted.
    st : float
        St' in effect.
    n : int
    params : sim.SimParams, optional
        The run's parameters (its hydrodynamic level and settings).
    analysis : dict, optional
        :func:`app.analysis.live_analysis` result.
    status : str
    cap_hits : int or str
        Steps that reached the simulation's cap on contact events
        (``sim.Simulation.n_event_cap_hits``), shown always, 0 included, so
        that a capped run is never hidden; red when > 0.
    cap_unit : str
        What the count counts (a replay: the whole file's steps).
    """
    a = analysis or {}
    alpha = a.get("alpha", float("nan"))
    alpha_txt = (f"{alpha:.2f} ± {a.get('alpha_err', float('nan')):.2f}"
                 if np.isfinite(alpha) else "–")
    items = [
        ("t", f"{t:.1f}", "a/U0", "gv-time"),
        ("steps/s", rate, "", "gv-rate"),
        ("St'", st_label(st), "", "gv-st"),
        ("N", f"{n}", "", "gv-n"),
        ("hydro", "" if params is None else params.hydro,
         "" if params is None else settings_label(params), "gv-hydro"),
        ("V̄", _fmt(a.get("V_bar")), "U0", "gv-vbar"),
        ("V<sub>c</sub>", _fmt(a.get("V_c")), "U0", "gv-vc"),
        ("α", alpha_txt, "", "gv-alpha"),
        ("event cap", f"{cap_hits}", cap_unit, "gv-cap"),
    ]
    # a capped step finished its motion without contact events: say it loudly
    attrs = {"gv-cap": ' title="steps that reached the cap on contact events per step"'
                       + (' style="color:#c62828"'
                          if isinstance(cap_hits, int) and cap_hits > 0 else "")}
    cells = " ".join(  # spaces between cells: the line may wrap at a narrow width
        f'<span style="margin-right:12px;white-space:nowrap">{k} '
        f'<b class="{cls}"{attrs.get(cls, "")}>{v}</b> '
        f'<span class="{cls}-u" style="color:#666">{u}</span></span>'
        for k, v, u, cls in items)
    colour = _STATUS_COLOURS.get(status, "#555")
    cells += (f'<span class="gv-status" style="color:{colour};font-weight:bold">'
              f'{status}</span>')
    return f'<div style="font-size:15px;line-height:28px">{cells}</div>'


def particles_html(png, t=None, size=None):
    """The particle panel: a heading and the image (PNG bytes) of time ``t``, a/U0.

    ``size``: the image's (width, height), px (default :data:`PARTICLE_SIZE`).
    """
    tt = "" if t is None else f" at t = {t:.1f}"
    w, h = PARTICLE_SIZE if size is None else (int(size[0]), int(size[1]))
    alt = "particles" if t is not None else "no image yet"
    return (f'<div style="font-size:13px;height:22px;white-space:nowrap">'
            f'<b>particles</b>{tt}</div><img width="{w}" height="{h}" alt="{alt}" '
            f'src="data:image/png;base64,{base64.b64encode(png).decode()}">')


def html_model(html, **kw):
    """A Panel HTML model (a Bokeh model) showing ``html``."""
    return _HTMLModel(text=html_text(html), disable_math=True, run_scripts=False, **kw)


def html_text(html):
    """``html`` as the text of a Panel HTML model.

    Its view decodes the text as HTML and shows the result as markup
    (``html_decode`` in Panel's ``html.ts``), so the markup is sent escaped,
    as Panel's HTML pane does.
    """
    return html_escape(html).replace('"', "&quot;")


def html_escape(text):
    """``text`` with ``&``, ``<`` and ``>`` escaped."""
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
