"""The dashboard of one browser session: what its widgets do, and the periodic update.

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

Where the parts live: the menus and URL arguments in :mod:`app.choices`,
the widgets, panels and layout in :mod:`app.widgets`, a run file's replay
data in :mod:`app.replay`.

What a person can do:

- St' (slider on a 1-2-5 log grid with 0 and inf at the ends) applies live
  to the running simulation; the running spectrum restarts from that moment
  (a spectrum across a change of St' mixes two states);
- N, hydrodynamic level, contact stepping, wall, seed and restitution
  restart the run from a new random configuration (spheres are not added or
  removed live); so do the presets and Reset. A preset sets the cell too
  (the long pipes of ``sim.PRESETS``): the N slider's range and the
  kymograph window follow the pipe's length (:func:`app.choices.n_max`,
  :func:`app.choices.default_window`), and the particle panel draws a long
  pipe in columns side by side;
- pause/resume; colour the spheres by speed or local density; the
  kymograph's time window; a speed limit in a/U0 per second;
- save the current run to a run file (on the server, or downloaded), open a
  run file (a path on the server, or uploaded) and replay it with a time
  slider; a bad file shows a message and the live run carries on;
- click a cell of the phase diagram (a sweep's St' x N, :mod:`app.phase`):
  the sliders take its St' and N (and the sweep's cell) and the run
  restarts, as if they had been moved (:meth:`Dashboard.run_phase_cell`).

URL query arguments set the first run and the view (see :mod:`app.choices`),
e.g. ``/?preset=d&hydro=rpy``.
"""

from __future__ import annotations

import io
import math
import os
import tempfile
import time as _time

import numpy as np

import panel as pn

import sim
from sim import SimParams

from .analysis import MAX_SAMPLES, live_analysis
from .choices import (CONTACT_CHOICES, CUSTOM, HYDRO_CHOICES, ST_GRID, WINDOWS, default_window,
                      hydro_options, n_max, nearest_st, params_from_args, preset_box,
                      preset_labels, preset_of, resolve_hydro, settings_label, st_label,
                      view_from_args)
from .phase import PhasePanel, slider_cell
from .replay import load_replay
from .session import DashboardSession
from .widgets import (PARTICLE_MAX_WIDTH, PARTICLE_SIZE, TITLE, Controls, Panels,
                      build_template, html_escape, readouts_html)
from .worker import params_summary

__all__ = ["Dashboard", "DEFAULT_HISTORY", "ST_GRID", "TITLE", "HYDRO_CHOICES",
           "hydro_options", "params_from_args", "settings_label"]

#: Most kymograph columns sent to the browser; longer windows are averaged
#: over blocks of samples.
MAX_KYMO_COLUMNS = 400
#: Samples of its run a tab keeps in memory by default (39 000 a/U0 at 0.3).
DEFAULT_HISTORY = 2 ** 17
#: Windows longer than this many samples are redrawn once a second only.
LONG_WINDOW_ROWS = 12000
#: Most kymograph cells (columns x z bins) sent to the browser per second:
#: twice the paper's cell at 5 Hz (400 x 80), so its kymograph is never held
#: back; a long pipe's image (320 bins) is redrawn at 2.5 Hz instead of
#: sending four times the data to a browser that shares the cores.
KYMO_CELLS_PER_S = 2 * 5 * MAX_KYMO_COLUMNS * 80


class Dashboard:
    """Widgets, panels and the periodic update of one browser session.

    Parameters
    ----------
    slots : app.session.SimSlots, optional
        Server-wide cap on running simulations.
    args : dict, optional
        URL query arguments (``pn.state.session_args``), see
        :mod:`app.choices`.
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
    phase_diagram : str, optional
        Sweep summary JSON for the phase-diagram panel (None: the panel
        says there is none; the server passes the repository's
        ``assets/phase_diagram.json`` by default).

    Attributes
    ----------
    controls : app.widgets.Controls
    panels : app.widgets.Panels
    template : panel.template.FastListTemplate
    replay : app.replay.ReplayData or None
        The run file being replayed.
    phase : app.phase.PhasePanel
        The phase-diagram panel.
    """

    def __init__(self, slots=None, args=None, base_params=None, period_ms=200, max_fps=6.0,
                 run_dir=None, history=None, phase_diagram=None):
        self.slots = slots
        self.history = DEFAULT_HISTORY if history is None else int(history)
        self.run_dir = None if run_dir is None else os.path.realpath(os.fspath(run_dir))
        self.period_ms = int(period_ms)
        self.max_fps = float(max_fps)
        args = {} if args is None else args
        warnings = []
        try:
            params = params_from_args(args, base_params)
        except ValueError as exc:
            params = SimParams.preset("b") if base_params is None else base_params
            warnings.append(f"ignored URL arguments: {exc}")
        self.params = params
        view = view_from_args(args, params)
        warnings += view.warnings
        self._view = view
        self.session = None
        self._syncing = False
        self._closed = False
        self.replay = None
        self._gen = -1
        self._last_version = -1
        self._last_kymo_version = -1
        self._last_image_key = None
        self._analysis_key = None
        self._replay_analysis_key = None
        self._last_kymo_push = -1e9
        self._kymo_cells = 0
        self._analysis = None
        self._kymo_vmax = 1.0
        self._last_status = None
        self._replay_changed = False
        self._replay_time = 0.0
        self._resume_after_replay = False
        self._lz_now = float(params.box[2])
        self.n_updates = 0
        self.n_kymo_updates = 0
        self.n_image_updates = 0
        self.controls = Controls(params, view, self._download)
        self._wire(self.controls)
        self.panels = Panels(float(params.box[2]))
        self.messages = self.panels.messages
        self.panels.show_readouts(self._readouts_html(None))
        self.phase = PhasePanel(phase_diagram, self.run_phase_cell)
        self.panels.phase = self.phase.pane
        self.template, self.replay_bar = build_template(self.controls, self.panels)
        for text in warnings:
            self.messages.show(text, "warning")
        self._start_session()
        if view.run:
            self.open_run_file(view.run, t=view.replay_t)

    def _wire(self, c):
        c.st.param.watch(self._on_st, "value")
        c.n.param.watch(self._on_restart_widget, "value_throttled")
        for wd in (c.hydro, c.contact, c.wall, c.seed):
            wd.param.watch(self._on_restart_widget, "value")
        c.restitution.param.watch(self._on_restart_widget, "value")
        c.preset.param.watch(self._on_preset, "value")
        c.pause.on_click(self._on_pause)
        c.reset.on_click(lambda e: self._restart("reset"))
        c.color.param.watch(self._on_color, "value")
        c.window.param.watch(lambda e: self._force_redraw(), "value")
        c.speed.param.watch(self._on_speed, "value")
        c.save.on_click(self._on_save)
        c.open.on_click(lambda e: self.open_run_file(c.open_path.value.strip()))
        c.upload.param.watch(self._on_upload, "value")
        c.replay_t.param.watch(lambda e: self._replay_dirty(), "value")
        c.live.on_click(lambda e: self.leave_replay())

    @property
    def message(self):
        """The text of the message bar ('' when hidden)."""
        return self.messages.text

    # ------------------------------------------------------------------ session

    def _start_session(self):
        if self.session is not None or self._closed:
            return True
        v = self._view
        s = DashboardSession(self.params, self.slots, paused=v.paused, speed_limit=v.speed,
                             window_size=PARTICLE_SIZE, color_by=v.color, max_fps=self.max_fps,
                             max_samples=self.history, max_width=PARTICLE_MAX_WIDTH)
        try:
            s.start()
        except RuntimeError as exc:
            self.messages.show(
                f"{exc}: this tab starts its simulation as soon as another tab is closed. "
                "Opening a run file for replay works meanwhile.", "warning", key="busy")
            return False
        self.session = s
        self.messages.clear("busy")
        return True

    def close(self, *_):
        """Stop and join the session's threads, drop its data (``on_session_destroyed``).

        Joins for at most 5 s (this runs on the server's event loop); a
        simulation thread still building its run then ends by itself right
        after, and frees its slot on the way out.
        """
        self._closed = True
        if self.session is not None:
            self.session.stop(timeout=5.0)
            self.session.buffer.reset(-1, 0)  # the history: the largest part of a tab
        self.replay = None
        self._analysis = None

    def _current_params(self):
        # from the defaults, not from the last run: settings a hook chose for
        # one menu entry must not stick to the next
        c = self.controls
        p = SimParams(st=c.st.value, n=int(c.n.value), box=self.params.box,
                      wall=bool(c.wall.value), seed=int(c.seed.value),
                      contact=CONTACT_CHOICES[c.contact.value],
                      restitution=c.restitution.value)
        return resolve_hydro(p, c.hydro.value)

    def _set_box(self, box, n):
        """Take the cell and N of a preset: the N slider's range and the
        kymograph window follow the pipe's length (the run restarts after this)."""
        box = tuple(float(b) for b in box)
        c = self.controls
        c.n.end = max(c.n.end, n)  # room for the new value first
        c.n.value = n
        c.n.end = max(n_max(box), n)
        if box == tuple(self.params.box):
            return
        self.params = self.params.replace(box=box)
        win = default_window(box[2])
        label = next((k for k, v in WINDOWS.items() if v == win), None)
        if label is not None and c.window.value != label:
            c.window.value = label

    def _restart(self, why):
        try:
            params = self._current_params()
        except ValueError as exc:
            self.messages.show(str(exc), "danger")
            return
        self.params = params
        if self.session is not None:
            self.session.worker.restart(params)
            self.messages.show(f"{why}: new run with {params_summary(params)}", "info",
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
        if self._syncing or event.new == CUSTOM:
            return
        name = preset_labels()[event.new]
        p = sim.PRESETS[name]
        self._syncing = True
        try:
            self._set_box(preset_box(name), p["n"])
            self.controls.st.value = nearest_st(p["st"])
        finally:
            self._syncing = False
        self._restart(f"preset {event.new}")

    def run_phase_cell(self, st, n):
        """Run the phase diagram's cell live: set the sliders to St', N and restart.

        As moving the sliders would (the sweep's cell, if another, as a
        preset sets it; a replay is left for the live run). A cell the
        sliders cannot show is refused with a note under the diagram
        (:func:`app.phase.slider_cell`).

        Parameters
        ----------
        st : float
            St' (``inf`` is the slider's inf).
        n : int
            Number of spheres.

        Returns
        -------
        bool
            True if the run restarted with that cell.
        """
        c = self.controls
        box = self.phase.box
        choice, n, note = slider_cell(st, n, (int(c.n.start), n_max(box)))
        if note is not None:
            self.phase.show_note(note)
            return False
        self.phase.show_note("")
        if self.replay is not None:
            self.leave_replay()
        self._syncing = True
        try:
            self._set_box(box, n)
            c.st.value = choice
        finally:
            self._syncing = False
        self._sync_preset()
        self._restart(f"phase diagram cell St' = {st_label(choice)}, N = {n}")
        return True

    def _sync_preset(self):
        c = self.controls
        label = preset_of(c.st.value, c.n.value, self.params.box)
        if label != c.preset.value:
            self._syncing = True
            try:
                c.preset.value = label
            finally:
                self._syncing = False

    def _on_pause(self, event):
        if self.session is None:
            return
        snap = self.session.buffer.latest()
        pause = self.controls.pause
        paused = snap is not None and snap.status == "paused" or pause.label == "Resume"
        if paused:
            self.session.worker.resume()
            pause.label = "Pause"
        else:
            self.session.worker.pause()
            pause.label = "Resume"

    def _on_color(self, event):
        if self.session is not None:
            self.session.render.set_color_by(event.new)

    def _on_speed(self, event):
        limit = self.controls.speeds[event.new]
        if self.session is not None:
            self.session.worker.set_speed_limit(limit)

    def _force_redraw(self):
        self._last_kymo_version = -1
        if self.replay is not None:
            self._replay_dirty()

    # ------------------------------------------------------------------ run files

    def _on_save(self, event):
        path = self.controls.save_path.value.strip()
        if not path:
            self.messages.show("give a file name to save the run to", "warning")
            return
        self.save_run_file(path, force=self.controls.overwrite.value)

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
        from granviz.runs.runfile import RunFileError

        if self.session is None:
            self.messages.show("no simulation is running in this tab", "warning")
            return False
        try:
            path = self._server_path(path)
            line = self.session.save(path, force=force)
        except (RunFileError, RuntimeError, OSError, ValueError) as exc:
            self.messages.show(f"could not save: {exc}", "danger")
            return False
        self.messages.show(line, "success", timeout=8.0)
        return True

    def _download(self):
        from granviz.runs.runfile import RunFileError

        if self.session is None:
            self.messages.show("no simulation is running in this tab", "warning")
            return None
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "granviz-run.h5")
            try:
                line = self.session.save(path, force=True)
            except (RunFileError, RuntimeError, OSError, ValueError) as exc:
                self.messages.show(f"could not save: {exc}", "danger")
                return None
            with open(path, "rb") as fh:
                data = fh.read()
        snap = self.session.buffer.latest()
        t = 0.0 if snap is None else snap.time
        self.controls.download.filename = f"granviz-run-t{t:.0f}.h5"
        self.messages.show(line.replace("saved " + path, "download prepared"), "success",
                           timeout=6.0)
        return io.BytesIO(data)

    def _on_upload(self, event):
        if not event.new:
            return
        name = self.controls.upload.filename or "uploaded file"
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
        from granviz.runs.runfile import RunFileError

        label = label or path
        if not path:
            self.messages.show("give the path of a run file to open", "warning")
            return False
        try:
            if not _uploaded:
                path = self._server_path(path)
            data = load_replay(path, label)
        except (RunFileError, OSError, ValueError, KeyError, TypeError) as exc:
            msg = str(exc).replace(path, label) if label != path else str(exc)
            self.messages.show(f"could not open the run file: {msg}", "danger", key="open")
            return False
        self._enter_replay(data, t)
        return True

    # ------------------------------------------------------------------ replay

    def _enter_replay(self, data, t=None):
        c = self.controls
        if self.replay is None and self.session is not None:
            snap = self.session.buffer.latest()
            self._resume_after_replay = snap is not None and snap.status == "running"
            self.session.worker.pause()
            c.pause.label = "Resume"
        self.replay = data
        ft = data.frame_times
        step = data.frame_step
        t0 = float(ft[-1]) if t is None else float(np.clip(t, ft[0], ft[-1]))
        c.replay_t.param.update(start=float(ft[0]), end=float(max(ft[-1], ft[0] + step)),
                                step=step, value=t0)
        self.messages.clear("open")
        c.replay_label.object = (
            f"<b>replaying</b> {html_escape(os.path.basename(str(data.label)))}<br>"
            f"{html_escape(params_summary(data.params))}, t = {ft[0]:g} .. {ft[-1]:g} a/U0")
        self.replay_bar.visible = True
        self._replay_dirty()

    def leave_replay(self):
        """Back to the live simulation (resumed if it ran before the replay)."""
        if self.replay is None:
            return
        self.replay = None
        self.controls.play.value = False
        self.replay_bar.visible = False
        if self.session is not None:
            self.session.render.follow_live()
            self.session.analysis.follow_live()
            if self._resume_after_replay:
                self.session.worker.resume()
                self.controls.pause.label = "Pause"
        self._reset_view()
        self._last_version = -1
        self._last_kymo_version = -1

    def _replay_dirty(self):
        self._replay_changed = True

    def _update_replay(self):
        r, c = self.replay, self.controls
        if c.play.value:
            t = c.replay_t.value + max(c.replay_t.step, 30.0 * self.period_ms / 1000)
            if t >= c.replay_t.end:
                t = c.replay_t.end
                c.play.value = False
            c.replay_t.value = t
        if self._replay_changed:
            self._replay_changed = False
            k = r.frame_index(float(c.replay_t.value))
            t_frame = float(r.frame_times[k])
            if self.session is not None:
                self.session.render.show_frame(r.positions[k], r.velocities[k], r.wall, r.box,
                                               t_frame)
            hi = r.sample_end(t_frame)
            rows = self._window_rows(r.dt_sample)
            lo = 0 if rows is None else max(0, hi - rows)
            self._lz_now = float(r.box[2])
            self._kymo_vmax = max(1.0, float(np.max(r.kymo)) if len(r.kymo) else 1.0)
            self._push_kymo(r.times[lo:hi], r.kymo[lo:hi], r.dt_sample)
            a_lo = max(0, hi - MAX_SAMPLES)
            args = (r.slab[a_lo:hi], r.kymo[a_lo:hi], r.v_bar[a_lo:hi], float(r.box[2]),
                    r.dt_sample, r.slab_height)
            if self.session is not None:
                self._replay_analysis_key = self.session.analysis.submit(*args)
            else:
                self._analysis = live_analysis(*args)
                self.panels.spectrum_plot.update(self._analysis)
            self._replay_time = t_frame
            if self.session is None:
                self.messages.show("particles are drawn by a session's render thread; "
                                   "this tab has none until a simulation slot is free",
                                   "warning", key="norender")
        if self.session is not None:
            self._update_image()
            got = self.session.analysis.latest()
            if got is not None and got[0] == self._replay_analysis_key != self._analysis_key:
                self._analysis_key = got[0]
                self._analysis = got[1]
                self.panels.spectrum_plot.update(got[1])
        self.panels.show_readouts(self._readouts_html(None, self._analysis,
                                                      replay_t=self._replay_time))

    # ------------------------------------------------------------------ update

    def _readouts_html(self, snap, analysis=None, replay_t=None):
        if replay_t is not None:
            p = self.replay.params
            # a run file keeps the count of its last flush: the whole file's
            return readouts_html(replay_t, "–", p.st, p.n, p, analysis, "replay",
                                 cap_hits=self.replay.n_event_cap_hits,
                                 cap_unit="steps in the file")
        if snap is None:
            p = self.params
            return readouts_html(0.0, "–", p.st, p.n, p, analysis, "starting")
        p = snap.params if snap.params is not None else self.params
        rate = f"{snap.steps_per_s:,.0f}" if snap.status == "running" else "0"
        return readouts_html(snap.time, rate, snap.st, p.n, p, analysis, snap.status,
                             cap_hits=snap.n_event_cap_hits)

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
            self.messages.render()
            return
        if self.session is None:
            self.messages.render()
            return
        snap = self.session.buffer.latest()
        if snap is None:
            return
        if snap.generation != self._gen:
            self._reset_view()
            self._gen = snap.generation
            self._last_kymo_version = -1
            self.panels.spectrum_plot.update(None)
        if snap.status != self._last_status:
            self._on_status(snap)
        if snap.version != self._last_version:
            self._last_version = snap.version
            rows = self._window_rows(snap.dt_sample)
            # a long window means copying and averaging up to 2**17 rows:
            # once a second is plenty for a picture that moves that little
            every = 0.0 if rows is not None and rows <= LONG_WINDOW_ROWS else 1.0
            every = max(every, self._kymo_cells / KYMO_CELLS_PER_S)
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
            self.panels.spectrum_plot.update(got[1])
        self.panels.show_readouts(self._readouts_html(snap, self._analysis))
        self.messages.render()

    def _on_status(self, snap):
        self._last_status = snap.status
        if snap.status == "error":
            self.messages.show(snap.message, "danger", key="sim")
        else:
            self.messages.clear("sim")
        pause = self.controls.pause
        want = "Resume" if snap.status == "paused" else "Pause"
        if snap.status in ("running", "paused") and pause.label != want:
            pause.label = want

    def _window_rows(self, dt_sample):
        win = WINDOWS.get(self.controls.window.value)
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
        self._kymo_cells = k.size
        self.panels.kymo_plot.update(t, k, self._lz_now, self._kymo_vmax)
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
                self.panels.show_particles(fr.png, fr.time, fr.size)
                self.n_image_updates += 1
        err = self.session.render.error if self.session is not None else None
        if err:
            self.messages.show(err, "danger", key="render")
        else:
            self.messages.clear("render")

    # ------------------------------------------------------------------ serving

    def servable(self):
        """The template, with the periodic callback and teardown registered.

        Call inside a server session (``pn.state.curdoc`` set).
        """
        pn.state.add_periodic_callback(self.update, period=self.period_ms)
        pn.state.on_session_destroyed(self.close)
        return self.template
