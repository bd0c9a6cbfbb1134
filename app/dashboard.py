"""The dashboard of one browser session: widgets, the three panels, readouts.

Threads (see :mod:`app.session`): the simulation runs in a
:class:`app.worker.SimWorker` thread, particle images are drawn by a
:class:`app.rendering.RenderWorker` thread (which creates, uses and closes
the PyVista plotter) and the running spectrum is computed by an
:class:`app.analysis.AnalysisWorker` thread; each only writes into the
session's buffer or its own result slot. Every Bokeh/Panel object here is
created and changed on the session's own thread only: in widget callbacks
and in :meth:`Dashboard.update`, the periodic callback (5 Hz) that pulls the
newest snapshot, history rows, image and analysis and updates the panels
(:mod:`app.plots` changes the figures' data sources in place).

What a person can do:

- St' (slider on a 1-2-5 log grid with 0 and inf at the ends) applies live
  to the running simulation; the running spectrum restarts from that moment
  (a spectrum across a change of St' mixes two states);
- N, hydrodynamic level, wall and seed restart the run from a new random
  configuration (spheres are not added or removed live); so do the paper
  presets (a)-(e) and Reset;
- pause/resume; colour the spheres by speed or local density; the
  kymograph's time window; a speed limit in a/U0 per second;
- save the current run to a run file (on the server, or downloaded), open a
  run file (a path on the server, or uploaded) and replay it with a time
  slider; a bad file shows a message and the live run carries on.

URL query arguments set the first run, e.g. ``/?preset=d&hydro=rpy``:
``preset``, ``st``, ``n``, ``hydro``, ``wall``, ``seed``, ``paused``,
``speed`` (a/U0 per s), ``color`` (speed|density), ``window`` (a/U0),
``run`` (a run file on the server to replay at once), ``replay_t`` (the
replay's first time, a/U0; default its end).
"""

from __future__ import annotations

import base64
import io
import math
import os
import tempfile
import time as _time

import numpy as np

import panel as pn
from panel.models import HTML as _HTMLModel

import sim
from sim import SimParams

from .analysis import MAX_SAMPLES, live_analysis
from .plots import KymographPlot, SpectrumPlot
from .rendering import encode_png
from .session import DashboardSession
from .worker import params_summary

__all__ = ["Dashboard", "ST_GRID", "TITLE"]

TITLE = "granviz: density waves in granular pipe flow (Ichiki 1995)"

#: St' choices of the slider: 0, a 1-2-5 log grid from 0.1 to 1000, inf.
ST_GRID = [0.0] + [m * 10.0 ** e for e in range(-1, 3) for m in (1, 2, 5)] + [1000.0, math.inf]

#: Paper runs of Table I, as labelled in the preset menu.
PRESET_LABELS = {
    "(a) St' = 0, N = 30": "a",
    "(b) St' = 10, N = 30": "b",
    "(c) St' = 100, N = 30": "c",
    "(d) St' = 10, N = 15": "d",
    "(e) St' = inf, N = 30": "e",
    "custom": "custom",
}

#: Extra entries of the hydrodynamics menu beside ``sim.HYDRO_LEVELS``:
#: name -> function(SimParams) -> SimParams of the run to start. This is the
#: hook for a fidelity chosen for the user (issue 5's ``auto``), e.g.
#: ``HYDRO_CHOICES["auto"] = lambda p: p.replace(**settings_for(p))``; the
#: readouts then show the level actually run.
HYDRO_CHOICES = {}

#: The menu entry a new session starts with when the URL names no level.
DEFAULT_HYDRO_CHOICE = "auto"


def _auto_fidelity(params, accuracy=0.01):
    """Issue 5's ``auto``: the cheapest measured settings within 1 % on V-bar.

    :func:`granviz.fidelity.choose_settings` picks them from the measured
    speed-accuracy table; the scene's own St', N, wall and seed are kept.
    """
    from granviz.fidelity import choose_settings
    return choose_settings(accuracy, scene=params).params


HYDRO_CHOICES["auto"] = _auto_fidelity


def settings_label(params):
    """The settings a run's hydrodynamics actually uses, in a few words.

    E.g. "r_lub 8, every 2, dt 0.3": lubrication cut-off (sd), terminal
    velocities refreshed every k steps (when k > 1), time step.
    """
    parts = []
    if params.hydro == "sd":
        parts.append(f"r_lub {params.r_lub:g}")
    if params.hydro != "none" and params.hydro_every > 1:
        parts.append(f"every {params.hydro_every}")
    parts.append(f"dt {params.dt:g}")
    return ", ".join(parts)


def hydro_options():
    """Entries of the hydrodynamics menu: ``sim.HYDRO_LEVELS``, then :data:`HYDRO_CHOICES`."""
    levels = list(sim.HYDRO_LEVELS)
    return levels + [k for k in HYDRO_CHOICES if k not in levels]


def resolve_hydro(params, choice):
    """The parameters to run for menu entry ``choice`` (a level or a hook)."""
    if choice in HYDRO_CHOICES and choice not in sim.HYDRO_LEVELS:
        return HYDRO_CHOICES[choice](params)
    return params.replace(hydro=choice)


WINDOWS = {"150 a/U0": 150.0, "300 a/U0": 300.0, "1000 a/U0": 1000.0,
           "3000 a/U0": 3000.0, "whole run": None}
SPEEDS = {"as fast as possible": None, "300 a/U0 per s": 300.0, "100 a/U0 per s": 100.0,
          "30 a/U0 per s": 30.0, "10 a/U0 per s": 10.0}

#: Most kymograph columns sent to the browser; longer windows are averaged
#: over blocks of samples.
MAX_KYMO_COLUMNS = 400
#: Samples of its run a tab keeps in memory by default (39 000 a/U0 at 0.3).
DEFAULT_HISTORY = 2 ** 17
#: Windows longer than this many samples are redrawn once a second only.
LONG_WINDOW_ROWS = 12000

PLOT_HEIGHT = 600
KYMO_WIDTH = 370
PARTICLE_SIZE = (200, PLOT_HEIGHT - 24)
SPECTRUM_WIDTH = 340


def _st_label(st):
    if math.isinf(st):
        return "∞"
    return f"{st:g}"


def _fmt(x, fmt="{:.3f}", none="–"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return fmt.format(x)


def _nearest_st(st):
    """The slider value nearest to ``st`` (in log St', 0 and inf exact)."""
    if st == 0 or math.isinf(st):
        return float(st)
    inner = np.array(ST_GRID[1:-1])
    return float(inner[np.argmin(np.abs(np.log(inner) - math.log(st)))])


def _arg(args, name, default=None):
    v = args.get(name)
    if v is None:
        return default
    if isinstance(v, (list, tuple)):
        v = v[-1] if v else None
    if isinstance(v, bytes):
        v = v.decode()
    return v


def params_from_args(args, base=None):
    """First run's :class:`sim.SimParams` from URL arguments (``args``: name -> str).

    ``preset`` (a-e) sets St' and N; ``st``, ``n``, ``hydro``, ``wall``,
    ``seed`` override. Raises ValueError naming the argument on bad input.
    """
    base = SimParams.preset("b") if base is None else base
    kw = {}
    preset = _arg(args, "preset")
    if preset is not None:
        if preset not in sim.PRESETS:
            raise ValueError(f"preset must be one of {sorted(sim.PRESETS)}, got {preset!r}")
        kw.update(sim.PRESETS[preset])
    for name, conv in (("st", float), ("n", int), ("seed", int)):
        v = _arg(args, name)
        if v is not None:
            try:
                kw[name] = conv(v)
            except ValueError:
                raise ValueError(f"URL argument {name}={v!r} is not a number") from None
    hydro = _arg(args, "hydro", DEFAULT_HYDRO_CHOICE if DEFAULT_HYDRO_CHOICE in HYDRO_CHOICES
                 else None)
    if hydro is not None and hydro not in HYDRO_CHOICES:
        kw["hydro"] = hydro
    wall = _arg(args, "wall")
    if wall is not None:
        kw["wall"] = wall.lower() in ("1", "true", "yes", "on")
    params = base.replace(**kw)
    return resolve_hydro(params, hydro) if hydro in HYDRO_CHOICES else params


class Dashboard:
    """Widgets, panels and the periodic update of one browser session.

    Parameters
    ----------
    slots : app.session.SimSlots, optional
        Server-wide cap on running simulations.
    args : dict, optional
        URL query arguments (``pn.state.session_args``), see the module
        docstring.
    base_params : sim.SimParams, optional
        Defaults before ``args`` (default: paper run (b) with the default
        hydrodynamic level).
    period_ms : int
        Period of :meth:`update` in a server session, ms (default 200: 5 Hz).
    max_fps : float
        Most particle images per second.
    run_dir : str, optional
        Directory on the server that run files are saved to and opened from;
        relative paths are taken inside it and paths leading out of it are
        refused (the server passes one: a browser should not read or write
        arbitrary files of the server's user). None: no restriction.
    history : int, optional
        Samples of its run the tab keeps in memory (default
        :data:`DEFAULT_HISTORY`); older ones are dropped, and a save says so.
    """

    def __init__(self, slots=None, args=None, base_params=None, period_ms=200, max_fps=6.0,
                 run_dir=None, history=None):
        self.slots = slots
        self.history = DEFAULT_HISTORY if history is None else int(history)
        self.run_dir = None if run_dir is None else os.path.realpath(os.fspath(run_dir))
        self.period_ms = int(period_ms)
        self.max_fps = float(max_fps)
        args = {} if args is None else args
        self._messages = []
        try:
            params = params_from_args(args, base_params)
        except ValueError as exc:
            params = SimParams.preset("b") if base_params is None else base_params
            self._messages.append(("warning", f"ignored URL arguments: {exc}"))
        self.params = params
        self._hydro_choice = _arg(args, "hydro", DEFAULT_HYDRO_CHOICE
                                  if DEFAULT_HYDRO_CHOICE in HYDRO_CHOICES else params.hydro)
        self._speed = None
        sp = _arg(args, "speed")
        if sp is not None:
            try:
                self._speed = float(sp)
            except ValueError:
                self._messages.append(("warning", f"ignored speed={sp!r}: not a number"))
        self._start_paused = (_arg(args, "paused", "0").lower() in ("1", "true", "yes"))
        color = _arg(args, "color", "speed")
        self._color = color if color in ("speed", "density") else "speed"
        win = _arg(args, "window")
        self._window = 1000.0
        if win is not None:
            try:
                self._window = None if win == "all" else float(win)
            except ValueError:
                pass
        self.session = None
        self._syncing = False
        self._closed = False
        self.replay = None          # dict of the run file being replayed
        self._gen = -1
        self._last_version = -1
        self._last_kymo_version = -1
        self._last_image_key = None
        self._analysis_key = None
        self._replay_analysis_key = None
        self._last_kymo_push = -1e9
        self._analysis = None
        self._kymo_vmax = 1.0
        self._readout_html = None
        self._last_status = None
        self._alerts = {}
        self._replay_changed = False
        self._replay_time = 0.0
        self._resume_after_replay = False
        self._lz_now = float(params.box[2])
        self.n_updates = 0
        self.n_kymo_updates = 0
        self.n_image_updates = 0
        self._build_widgets()
        self._build_panels()
        self.template = self._build_template()
        for kind, text in self._messages:
            self._show_message(text, kind)
        run = _arg(args, "run")
        self._start_session()
        if run:
            rt = _arg(args, "replay_t")
            try:
                rt = None if rt is None else float(rt)
            except ValueError:
                rt = None
            self.open_run_file(run, t=rt)

    # ------------------------------------------------------------------ widgets

    def _build_widgets(self):
        p = self.params
        w = pn.widgets
        preset = next((k for k, v in PRESET_LABELS.items()
                       if v != "custom" and sim.PRESETS[v]["st"] == p.st
                       and sim.PRESETS[v]["n"] == p.n), "custom")
        self.w_preset = w.Select(label="Paper run (Table I)", options=list(PRESET_LABELS),
                                 value=preset)
        st0 = _nearest_st(p.st)
        self.w_st = w.DiscreteSlider(label="St' (live)", options={_st_label(s): s for s in ST_GRID},
                                     value=st0, css_classes=["gv-st-slider"])
        self.w_n = w.IntSlider(label="N spheres (restarts)", start=1, end=60, value=p.n,
                               css_classes=["gv-n-slider"])
        levels = hydro_options()
        choice = self._hydro_choice if self._hydro_choice in levels else p.hydro
        self.w_hydro = w.Select(label="Hydrodynamics (restarts)", options=levels,
                                value=choice if choice in levels else levels[-1])
        self.w_wall = w.Checkbox(label="wall of fixed spheres (restarts)", value=p.wall)
        self.w_seed = w.IntInput(label="seed (restarts)", value=p.seed, start=0, step=1)
        self.w_pause = w.Button(label="Pause", color="primary", css_classes=["gv-pause"])
        self.w_reset = w.Button(label="Reset", color="default", css_classes=["gv-reset"])
        self.w_color = w.RadioButtonGroup(label="colour spheres by", options=["speed", "density"],
                                          value=self._color, color="primary")
        win_label = next((k for k, v in WINDOWS.items() if v == self._window), "1000 a/U0")
        self.w_window = w.Select(label="Kymograph window", options=list(WINDOWS), value=win_label)
        sp_label = next((k for k, v in SPEEDS.items() if v == self._speed), None)
        if sp_label is None:
            sp_label = f"{self._speed:g} a/U0 per s"
            SPEEDS_LOCAL = dict(SPEEDS)
            SPEEDS_LOCAL[sp_label] = self._speed
            self._speeds = SPEEDS_LOCAL
        else:
            self._speeds = dict(SPEEDS)
        self.w_speed = w.Select(label="Speed limit", options=list(self._speeds), value=sp_label)

        stamp = _time.strftime("%Y%m%d-%H%M%S")
        self.w_save_path = w.TextInput(label="Run file on the server",
                                       value=f"granviz-run-{stamp}.h5",
                                       css_classes=["gv-save-path"])
        self.w_overwrite = w.Checkbox(label="overwrite", value=False)
        self.w_save = w.Button(label="Save run file", css_classes=["gv-save"])
        self.w_download = w.FileDownload(callback=self._download, filename="granviz-run.h5",
                                         label="Download run file", color="default",
                                         css_classes=["gv-download"])
        self.w_open_path = w.TextInput(label="Open run file (path on the server)",
                                       placeholder="run.h5", css_classes=["gv-open-path"])
        self.w_open = w.Button(label="Open and replay", css_classes=["gv-open"])
        self.w_upload = w.FileInput(accept=".h5,.hdf5", multiple=False, css_classes=["gv-upload"])
        self.w_replay_t = w.FloatSlider(label="Replay time (a/U0)", start=0.0, end=1.0, step=1.5,
                                        value=0.0, css_classes=["gv-replay-t"],
                                        sizing_mode="stretch_width", margin=(0, 15))
        self.w_play = w.Toggle(label="▶ play", value=False, width=80, margin=(12, 5))
        self.w_live = w.Button(label="Back to live", color="warning", width=110,
                               margin=(12, 5), css_classes=["gv-live"])
        self.p_replay_label = pn.pane.HTML("", width=300, margin=(0, 5),
                                           styles={"font-size": "13px"})

        self.w_st.param.watch(self._on_st, "value")
        self.w_n.param.watch(self._on_restart_widget, "value_throttled")
        for wd in (self.w_hydro, self.w_wall, self.w_seed):
            wd.param.watch(self._on_restart_widget, "value")
        self.w_preset.param.watch(self._on_preset, "value")
        self.w_pause.on_click(self._on_pause)
        self.w_reset.on_click(lambda e: self._restart("reset"))
        self.w_color.param.watch(self._on_color, "value")
        self.w_window.param.watch(lambda e: self._force_redraw(), "value")
        self.w_speed.param.watch(self._on_speed, "value")
        self.w_save.on_click(self._on_save)
        self.w_open.on_click(lambda e: self.open_run_file(self.w_open_path.value.strip()))
        self.w_upload.param.watch(self._on_upload, "value")
        self.w_replay_t.param.watch(lambda e: self._replay_dirty(), "value")
        self.w_live.on_click(lambda e: self.leave_replay())

    # ------------------------------------------------------------------ panels

    def _build_panels(self):
        lz = float(self.params.box[2])
        self.kymo_plot = KymographPlot(lz, width=KYMO_WIDTH, height=PLOT_HEIGHT,
                                       css_classes=["gv-kymo"])
        self.spectrum_plot = SpectrumPlot(width=SPECTRUM_WIDTH, height=PLOT_HEIGHT,
                                          css_classes=["gv-spectrum"])
        self.p_kymo = pn.pane.Bokeh(self.kymo_plot.figure, sizing_mode="fixed")
        self.p_spectrum = pn.pane.Bokeh(self.spectrum_plot.figure, sizing_mode="fixed")
        w, h = PARTICLE_SIZE
        self._blank_png = encode_png(np.full((h, w, 3), 255, np.uint8))
        # The two panels that change on every refresh are bare HTML models
        # (Panel's, set directly): setting .text costs ~0.1 ms on the server,
        # where a Panel HTML/PNG pane costs ~5 ms of parameter machinery. In
        # the browser their view only replaces its innerHTML, where a Bokeh
        # Div re-renders and lays out the whole document, plots included, on
        # every change (measured with the Chrome profiler: ~1.1 s of every
        # 10 s of the page's main thread went to that layout and repaint).
        self._div_particles = _html_model(self._particles_html(self._blank_png), width=w,
                                          height=h + 24, css_classes=["gv-particles"])
        # no fixed height: where the readouts wrap into a second line (narrow
        # windows, long settings labels) the panels below move down instead
        # of being overlapped
        self._div_readouts = _html_model(self._readouts_html(None),
                                         sizing_mode="stretch_width", min_height=30,
                                         css_classes=["gv-readouts"])
        self.p_particles = pn.pane.Bokeh(self._div_particles, sizing_mode="fixed",
                                         margin=(0, 5))
        self.p_readouts = pn.pane.Bokeh(self._div_readouts, sizing_mode="stretch_width",
                                        margin=(0, 5))
        self.p_alert = pn.pane.Alert("", alert_type="info", visible=False,
                                     css_classes=["gv-alert"], sizing_mode="stretch_width",
                                     margin=(0, 5))

    def _particles_html(self, png, t=None):
        tt = "" if t is None else f" at t = {t:.1f}"
        w, h = PARTICLE_SIZE
        alt = "particles" if t is not None else "no image yet"
        return (f'<div style="font-size:13px;height:22px;white-space:nowrap">'
                f'<b>particles</b>{tt}</div><img width="{w}" height="{h}" alt="{alt}" '
                f'src="data:image/png;base64,{base64.b64encode(png).decode()}">')

    def _build_template(self):
        from .server import local_fast_design

        sim_box = pn.Column(
            pn.pane.Markdown("#### Simulation", margin=(0, 5)),
            self.w_preset, self.w_st, self.w_n, self.w_hydro, self.w_wall, self.w_seed,
            self.w_speed, pn.Row(self.w_pause, self.w_reset),
            sizing_mode="stretch_width")
        view_box = pn.Column(pn.pane.Markdown("#### View", margin=(0, 5)),
                             self.w_color, self.w_window, sizing_mode="stretch_width")
        file_box = pn.Column(
            pn.pane.Markdown("#### Run files", margin=(0, 5)),
            self.w_save_path, pn.Row(self.w_save, self.w_overwrite), self.w_download,
            self.w_open_path, self.w_open, self.w_upload, sizing_mode="stretch_width")
        # full-width inputs: at their default 300 px they overflow the
        # 280 px sidebar and are cut at its edge
        for wd in (self.w_preset, self.w_st, self.w_n, self.w_hydro, self.w_seed,
                   self.w_speed, self.w_window, self.w_save_path, self.w_open_path,
                   self.w_upload):
            wd.sizing_mode = "stretch_width"
            wd.width = None
        # the replay controls sit above the panels, shown only while replaying
        self.p_replay_bar = pn.Row(self.p_replay_label, self.w_replay_t, self.w_play,
                                   self.w_live, visible=False, sizing_mode="stretch_width",
                                   css_classes=["gv-replay-bar"])
        main = pn.Column(
            self.p_alert, self.p_replay_bar, self.p_readouts,
            # the panels need ~950 px side by side: narrower, the spectrum
            # wraps below the others instead of running off the page
            pn.FlexBox(self.p_kymo, self.p_particles, self.p_spectrum, flex_wrap="wrap",
                       sizing_mode="stretch_width"),
            sizing_mode="stretch_width")
        return pn.template.FastListTemplate(
            title=TITLE, sidebar=[sim_box, view_box, file_box], main=[main],
            design=local_fast_design(), sidebar_width=280, theme_toggle=False,
            header_background="#1f4e79", accent_base_color="#1f4e79",
            main_layout=None, busy_indicator=None)  # 5 Hz updates keep it spinning

    # ------------------------------------------------------------------ session

    def _start_session(self):
        if self.session is not None or self._closed:
            return True
        s = DashboardSession(self.params, self.slots, paused=self._start_paused,
                             speed_limit=self._speed, window_size=PARTICLE_SIZE,
                             color_by=self._color, max_fps=self.max_fps,
                             max_samples=self.history)
        try:
            s.start()
        except RuntimeError as exc:
            self._show_message(
                f"{exc}: this tab starts its simulation as soon as another tab is closed. "
                "Opening a run file for replay works meanwhile.", "warning", key="busy")
            return False
        self.session = s
        self._clear_message("busy")
        return True

    def close(self, *_):
        """Stop and join the session's threads (``on_session_destroyed``).

        Joins for at most 5 s (this runs on the server's event loop); a
        simulation thread still building its run then ends by itself right
        after, and frees its slot on the way out.
        """
        self._closed = True
        if self.session is not None:
            self.session.stop(timeout=5.0)

    def _current_params(self):
        # from the defaults, not from the last run: settings a hook chose for
        # one menu entry must not stick to the next
        p = SimParams(st=self.w_st.value, n=int(self.w_n.value), box=self.params.box,
                      wall=bool(self.w_wall.value), seed=int(self.w_seed.value))
        return resolve_hydro(p, self.w_hydro.value)

    def _restart(self, why):
        try:
            params = self._current_params()
        except ValueError as exc:
            self._show_message(str(exc), "danger")
            return
        self.params = params
        if self.session is not None:
            self.session.worker.restart(params)
            self._show_message(f"{why}: new run with {params_summary(params)}", "info",
                               key="restart", timeout=4.0)
        self._reset_view()

    def _reset_view(self):
        self._gen = -1
        self._analysis = None
        self._analysis_key = None
        self._kymo_vmax = 1.0

    # ------------------------------------------------------------------ callbacks

    def _on_st(self, event):
        if self._syncing:
            return
        if self.session is not None:
            self.session.worker.set_st(event.new)
        self._sync_preset()

    def _on_restart_widget(self, event):
        if self._syncing:
            return
        self._sync_preset()
        self._restart(f"{event.obj.label.split(' (')[0]} changed")

    def _on_preset(self, event):
        if self._syncing or event.new == "custom":
            return
        p = sim.PRESETS[PRESET_LABELS[event.new]]
        self._syncing = True
        try:
            self.w_st.value = _nearest_st(p["st"])
            self.w_n.value = p["n"]
        finally:
            self._syncing = False
        self._restart(f"paper run {event.new}")

    def _sync_preset(self):
        label = next((k for k, v in PRESET_LABELS.items()
                      if v != "custom" and sim.PRESETS[v]["st"] == self.w_st.value
                      and sim.PRESETS[v]["n"] == self.w_n.value), "custom")
        if label != self.w_preset.value:
            self._syncing = True
            try:
                self.w_preset.value = label
            finally:
                self._syncing = False

    def _on_pause(self, event):
        if self.session is None:
            return
        snap = self.session.buffer.latest()
        paused = snap is not None and snap.status == "paused" or self.w_pause.label == "Resume"
        if paused:
            self.session.worker.resume()
            self.w_pause.label = "Pause"
        else:
            self.session.worker.pause()
            self.w_pause.label = "Resume"

    def _on_color(self, event):
        if self.session is not None:
            self.session.render.set_color_by(event.new)

    def _on_speed(self, event):
        limit = self._speeds[event.new]
        if self.session is not None:
            self.session.worker.set_speed_limit(limit)

    def _force_redraw(self):
        self._last_kymo_version = -1
        if self.replay is not None:
            self._replay_dirty()

    # -- run files

    def _on_save(self, event):
        path = self.w_save_path.value.strip()
        if not path:
            self._show_message("give a file name to save the run to", "warning")
            return
        self.save_run_file(path, force=self.w_overwrite.value)

    def _server_path(self, path):
        """``path`` resolved in :attr:`run_dir`; ValueError if it leads outside."""
        if self.run_dir is None:
            return os.fspath(path)
        full = os.path.realpath(os.path.join(self.run_dir, os.fspath(path)))
        if os.path.commonpath([full, self.run_dir]) != self.run_dir:
            raise ValueError(f"{path} is outside the run directory {self.run_dir} "
                             "(start granviz serve with --run-dir to use another)")
        return full

    def save_run_file(self, path, force=False):
        """Save the live run to ``path`` on the server; returns True on success."""
        from granviz.runfile import RunFileError

        if self.session is None:
            self._show_message("no simulation is running in this tab", "warning")
            return False
        try:
            path = self._server_path(path)
            line = self.session.save(path, force=force)
        except (RunFileError, RuntimeError, OSError, ValueError) as exc:
            self._show_message(f"could not save: {exc}", "danger")
            return False
        self._show_message(line, "success", timeout=8.0)
        return True

    def _download(self):
        from granviz.runfile import RunFileError

        if self.session is None:
            self._show_message("no simulation is running in this tab", "warning")
            return None
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "granviz-run.h5")
            try:
                line = self.session.save(path, force=True)
            except (RunFileError, RuntimeError, OSError, ValueError) as exc:
                self._show_message(f"could not save: {exc}", "danger")
                return None
            with open(path, "rb") as fh:
                data = fh.read()
        snap = self.session.buffer.latest()
        t = 0.0 if snap is None else snap.time
        self.w_download.filename = f"granviz-run-t{t:.0f}.h5"
        self._show_message(line.replace("saved " + path, "download prepared"), "success",
                           timeout=6.0)
        return io.BytesIO(data)

    def _on_upload(self, event):
        if not event.new:
            return
        name = self.w_upload.filename or "uploaded file"
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, os.path.basename(name) or "upload.h5")
            with open(path, "wb") as fh:
                fh.write(event.new)
            self.open_run_file(path, label=name, _uploaded=True)

    def open_run_file(self, path, label=None, t=None, _uploaded=False):
        """Open a run file and replay it; a bad file shows a message.

        ``path`` is resolved in :attr:`run_dir`; ``t``: first replay time,
        a/U0 (default the last frame).

        Returns
        -------
        bool
            True if the replay started.
        """
        from granviz.runfile import RunFileError, open_run

        label = label or path
        if not path:
            self._show_message("give the path of a run file to open", "warning")
            return False
        try:
            if not _uploaded:
                path = self._server_path(path)
            with open_run(path) as rf:
                data = {
                    "label": label, "params": rf.params, "box": rf.box,
                    "dt_sample": rf.dt_sample, "times": rf.sample_times,
                    "kymo": rf.kymograph, "slab": rf.slab_density, "v_bar": rf.v_bar,
                    "frame_times": rf.frame_times, "positions": rf.positions,
                    "velocities": rf.velocities, "wall": rf.wall_positions,
                    "slab_height": float(rf.box[2]) / max(1, rf.slab_density.shape[1]),
                }
            if len(data["frame_times"]) == 0:
                raise RunFileError(f"{label} holds no particle frames to replay")
            if len(data["times"]) == 0:
                raise RunFileError(f"{label} holds no samples to replay")
        except (RunFileError, OSError, ValueError, KeyError, TypeError) as exc:
            msg = str(exc).replace(path, label) if label != path else str(exc)
            self._show_message(f"could not open the run file: {msg}", "danger", key="open")
            return False
        self._enter_replay(data, t)
        return True

    def _enter_replay(self, data, t=None):
        if self.replay is None and self.session is not None:
            snap = self.session.buffer.latest()
            self._resume_after_replay = snap is not None and snap.status == "running"
            self.session.worker.pause()
            self.w_pause.label = "Resume"
        self.replay = data
        ft = data["frame_times"]
        step = float(np.median(np.diff(ft))) if len(ft) > 1 else 1.0
        t0 = float(ft[-1]) if t is None else float(np.clip(t, ft[0], ft[-1]))
        self.w_replay_t.param.update(start=float(ft[0]), end=float(max(ft[-1], ft[0] + step)),
                                     step=step, value=t0)
        self._clear_message("open")
        p = data["params"]
        self.p_replay_label.object = (
            f"<b>replaying</b> {_html_escape(os.path.basename(str(data['label'])))}<br>"
            f"{_html_escape(params_summary(p))}, t = {ft[0]:g} .. {ft[-1]:g} a/U0")
        self.p_replay_bar.visible = True
        self._replay_dirty()

    def leave_replay(self):
        """Back to the live simulation (resumed if it ran before the replay)."""
        if self.replay is None:
            return
        self.replay = None
        self.w_play.value = False
        self.p_replay_bar.visible = False
        if self.session is not None:
            self.session.render.follow_live()
            self.session.analysis.follow_live()
            if self._resume_after_replay:
                self.session.worker.resume()
                self.w_pause.label = "Pause"
        self._reset_view()
        self._last_version = -1
        self._last_kymo_version = -1

    def _replay_dirty(self):
        self._replay_changed = True

    # ------------------------------------------------------------------ messages

    def _show_message(self, text, kind="info", key=None, timeout=None):
        self._alerts[key or text] = (kind, text,
                                     None if timeout is None else _time.monotonic() + timeout)
        self._render_alerts()

    def _clear_message(self, key):
        alerts = self._alerts
        if key in alerts:
            del alerts[key]
            self._render_alerts()

    def _render_alerts(self):
        alerts = self._alerts
        now = _time.monotonic()
        for k in [k for k, (_, _, until) in alerts.items() if until is not None and until < now]:
            del alerts[k]
        if not alerts:
            if self.p_alert.visible:
                self.p_alert.visible = False
            return
        order = {"danger": 0, "warning": 1, "success": 2, "info": 3}
        items = sorted(alerts.values(), key=lambda a: order.get(a[0], 9))
        kind = items[0][0]
        text = "<br>".join(_html_escape(t) for _, t, _ in items)
        if self.p_alert.object != text or self.p_alert.alert_type != kind:
            self.p_alert.param.update(object=text, alert_type=kind)
        self.p_alert.visible = True

    @property
    def message(self):
        """The text of the message bar ('' when hidden)."""
        return self.p_alert.object if self.p_alert.visible else ""

    # ------------------------------------------------------------------ readouts

    def _readouts_html(self, snap, analysis=None, replay_t=None):
        a = analysis or {}
        hydro = self.params.hydro
        run_params = self.params
        if replay_t is not None:
            p = self.replay["params"]
            t, rate, st, n, status = replay_t, "–", p.st, p.n, "replay"
            hydro = p.hydro
            run_params = p
        elif snap is None:
            t, rate, st, n, status = 0.0, "–", self.params.st, self.params.n, "starting"
        else:
            if snap.params is not None:
                hydro = snap.params.hydro
                run_params = snap.params
            t = snap.time
            rate = f"{snap.steps_per_s:,.0f}" if snap.status == "running" else "0"
            st = snap.st
            n = snap.params.n if snap.params is not None else self.params.n
            status = snap.status
        alpha = a.get("alpha", float("nan"))
        alpha_txt = (f"{alpha:.2f} ± {a.get('alpha_err', float('nan')):.2f}"
                     if np.isfinite(alpha) else "–")
        items = [
            ("t", f"{t:.1f}", "a/U0", "gv-time"),
            ("steps/s", rate, "", "gv-rate"),
            ("St'", _st_label(st), "", "gv-st"),
            ("N", f"{n}", "", "gv-n"),
            ("hydro", hydro, settings_label(run_params) if run_params is not None else "",
             "gv-hydro"),
            ("V̄", _fmt(a.get("V_bar")), "U0", "gv-vbar"),
            ("V<sub>c</sub>", _fmt(a.get("V_c")), "U0", "gv-vc"),
            ("α", alpha_txt, "", "gv-alpha"),
        ]
        cells = " ".join(  # spaces between cells: the line may wrap at a narrow width
            f'<span style="margin-right:12px;white-space:nowrap">{k} '
            f'<b class="{cls}">{v}</b> <span class="{cls}-u" style="color:#666">{u}</span></span>'
            for k, v, u, cls in items)
        colour = {"running": "#2e7d32", "paused": "#b26a00", "error": "#c62828",
                  "replay": "#1f4e79"}.get(status, "#555")
        cells += (f'<span class="gv-status" style="color:{colour};font-weight:bold">'
                  f'{status}</span>')
        return f'<div style="font-size:15px;line-height:28px">{cells}</div>'

    def _set_readouts(self, html):
        if html != self._readout_html:
            self._div_readouts.text = _html_text(html)
            self._readout_html = html

    # ------------------------------------------------------------------ update

    def update(self):
        """Periodic callback: pull the newest data and refresh the panels.

        Runs on the session's thread; never blocks on the simulation.
        """
        if self._closed:
            return
        self.n_updates += 1
        if self.session is None:
            self._start_session()
        if self.replay is not None:
            self._update_replay()
            self._render_alerts()
            return
        if self.session is None:
            self._render_alerts()
            return
        snap = self.session.buffer.latest()
        if snap is None:
            return
        if snap.generation != self._gen:
            self._gen = snap.generation
            self._reset_view()
            self._gen = snap.generation
            self._last_kymo_version = -1
            self.spectrum_plot.update(None)
        if snap.status != self._last_status:
            self._on_status(snap)
        if snap.version != self._last_version:
            self._last_version = snap.version
            rows = self._window_rows(snap.dt_sample)
            # a long window means copying and averaging up to 2**17 rows:
            # once a second is plenty for a picture that moves that little
            every = 0.0 if rows is not None and rows <= LONG_WINDOW_ROWS else 1.0
            now = _time.monotonic()
            if (snap.version != self._last_kymo_version
                    and now - self._last_kymo_push >= every):
                self._update_kymo_live(snap)
                self._last_kymo_version = snap.version
                self._last_kymo_push = now
        self._update_image()
        got = self.session.analysis.latest()
        if (got is not None and got[0] != self._analysis_key and got[0][0] == "live"
                and got[0][1] == snap.generation):
            self._analysis_key = got[0]
            self._analysis = got[1]
            self.spectrum_plot.update(got[1])
        self._set_readouts(self._readouts_html(snap, self._analysis))
        self._render_alerts()

    def _on_status(self, snap):
        self._last_status = snap.status
        if snap.status == "error":
            self._show_message(snap.message, "danger", key="sim")
        else:
            self._clear_message("sim")
        want = "Resume" if snap.status == "paused" else "Pause"
        if snap.status in ("running", "paused") and self.w_pause.label != want:
            self.w_pause.label = want

    def _window_rows(self, dt_sample):
        win = WINDOWS.get(self.w_window.value)
        return None if win is None else int(round(win / dt_sample)) + 1

    def _push_kymo(self, t, k, dt_sample):
        if len(t) > MAX_KYMO_COLUMNS:
            # average blocks of m samples, aligned on absolute sample indices
            # so that a block keeps its value while the window scrolls
            m = int(math.ceil(len(t) / MAX_KYMO_COLUMNS))
            off = (-int(round(t[0] / dt_sample))) % m
            n = ((len(t) - off) // m) * m
            t = t[off:off + n].reshape(-1, m).mean(axis=1)
            k = k[off:off + n].reshape(-1, m, k.shape[1]).mean(axis=1)
        if len(k):
            self._kymo_vmax = max(self._kymo_vmax, float(np.max(k)))
        self.kymo_plot.update(t, k, self._lz_now, self._kymo_vmax)
        self.n_kymo_updates += 1

    def _update_kymo_live(self, snap):
        rows = self._window_rows(snap.dt_sample)
        s = self.session.buffer.samples(last=rows, columns=("time", "kymo"))
        if s["generation"] != snap.generation or not len(s["time"]):
            return
        self._lz_now = float(snap.box[2])
        self._push_kymo(s["time"], s["kymo"], snap.dt_sample)

    def _update_image(self):
        fr = self.session.render.latest() if self.session is not None else None
        if fr is not None and fr.key != self._last_image_key:
            if (self.replay is None) == (fr.key[0] == "live"):
                self._last_image_key = fr.key
                self._div_particles.text = _html_text(self._particles_html(fr.png, fr.time))
                self.n_image_updates += 1
        err = self.session.render.error if self.session is not None else None
        if err:
            self._show_message(err, "danger", key="render")
        else:
            self._clear_message("render")

    # -- replay

    def _update_replay(self):
        r = self.replay
        if self.w_play.value:
            t = self.w_replay_t.value + max(self.w_replay_t.step, 30.0 * self.period_ms / 1000)
            if t >= self.w_replay_t.end:
                t = self.w_replay_t.end
                self.w_play.value = False
            self.w_replay_t.value = t
        if self._replay_changed:
            self._replay_changed = False
            t = float(self.w_replay_t.value)
            k = int(np.clip(np.searchsorted(r["frame_times"], t + 1e-9) - 1, 0,
                            len(r["frame_times"]) - 1))
            t_frame = float(r["frame_times"][k])
            if self.session is not None:
                self.session.render.show_frame(r["positions"][k], r["velocities"][k],
                                               r["wall"], r["box"], t_frame)
            hi = int(np.searchsorted(r["times"], t_frame + 1e-9))
            rows = self._window_rows(r["dt_sample"])
            lo = 0 if rows is None else max(0, hi - rows)
            self._lz_now = float(r["box"][2])
            self._kymo_vmax = max(1.0, float(np.max(r["kymo"])) if len(r["kymo"]) else 1.0)
            self._push_kymo(r["times"][lo:hi], r["kymo"][lo:hi], r["dt_sample"])
            a_lo = max(0, hi - MAX_SAMPLES)
            args = (r["slab"][a_lo:hi], r["kymo"][a_lo:hi], r["v_bar"][a_lo:hi],
                    float(r["box"][2]), r["dt_sample"], r["slab_height"])
            if self.session is not None:
                self._replay_analysis_key = self.session.analysis.submit(*args)
            else:
                self._analysis = live_analysis(*args)
                self.spectrum_plot.update(self._analysis)
            self._replay_time = t_frame
            if self.session is None:
                self._show_message("particles are drawn by a session's render thread; "
                                   "this tab has none until a simulation slot is free",
                                   "warning", key="norender")
        if self.session is not None:
            self._update_image()
            got = self.session.analysis.latest()
            if got is not None and got[0] == self._replay_analysis_key != self._analysis_key:
                self._analysis_key = got[0]
                self._analysis = got[1]
                self.spectrum_plot.update(got[1])
        self._set_readouts(self._readouts_html(None, self._analysis,
                                               replay_t=self._replay_time))

    # ------------------------------------------------------------------ serving

    def servable(self):
        """The template, with the periodic callback and teardown registered.

        Call inside a server session (``pn.state.curdoc`` set).
        """
        pn.state.add_periodic_callback(self.update, period=self.period_ms)
        pn.state.on_session_destroyed(self.close)
        return self.template


def _html_model(html, **kw):
    """A Panel HTML model (a Bokeh model) showing ``html``."""
    return _HTMLModel(text=_html_text(html), disable_math=True, run_scripts=False, **kw)


def _html_text(html):
    """``html`` as the text of a Panel HTML model.

    Its view decodes the text as HTML and shows the result as markup
    (``html_decode`` in Panel's ``html.ts``), so the markup is sent escaped,
    as Panel's HTML pane does.
    """
    return _html_escape(html).replace('"', "&quot;")


def _html_escape(text):
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))
