"""The dashboard object without a server: widgets, updates, run files, the cap.

:meth:`app.dashboard.Dashboard.update` is the periodic callback; here it is
called by hand, as the server would call it on the session's thread.
"""

import html
import re
import time

import numpy as np
import pytest

from app.dashboard import Dashboard
from app.session import SimSlots

ARGS = {"hydro": "none", "n": "12", "seed": "2"}


def readout(dash, cls):
    text = html.unescape(dash.panels.readouts_model.text)
    m = re.search(rf'class="{cls}"[^>]*>([^<]*)<', text)
    return m.group(1) if m else None


def pump(dash, until, timeout=30.0, what="condition"):
    """Call ``dash.update()`` until ``until()`` holds, then once more.

    A predicate that reads ``dash.session.buffer`` can see a snapshot the
    simulation thread published after that ``update()`` ran; the last call
    shows at least that snapshot, so readouts asserted next belong to it.
    """
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        dash.update()
        if until():
            dash.update()
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def dash():
    d = Dashboard(args=dict(ARGS))
    yield d
    d.close()
    assert all(not t.is_alive() for t in d.session.threads())


def test_updates_show_time_live_st_and_pause(dash):
    pump(dash, lambda: float(readout(dash, "gv-time")) > 1.0, what="time to advance")
    assert readout(dash, "gv-status") == "running"
    assert dash.panels.kymo_plot.n_updates > 0
    pump(dash, lambda: dash.n_image_updates > 0, what="a particle image")
    assert 'src="data:image/png;base64,' in html.unescape(dash.panels.particles_model.text)
    dash.controls.st.value = 100.0
    pump(dash, lambda: readout(dash, "gv-st") == "100", what="St' = 100 on screen")
    assert dash.session.buffer.latest().st == 100.0
    assert dash.controls.preset.value == "custom"
    dash.controls.st.value = float("inf")
    pump(dash, lambda: readout(dash, "gv-st") == "∞", what="St' = inf on screen")
    dash.controls.pause.clicks += 1
    pump(dash, lambda: readout(dash, "gv-status") == "paused", what="pause")
    t1 = readout(dash, "gv-time")
    for _ in range(10):
        dash.update()
        time.sleep(0.03)
    assert readout(dash, "gv-time") == t1
    assert dash.controls.pause.name == "Resume"
    dash.controls.pause.clicks += 1
    pump(dash, lambda: readout(dash, "gv-time") != t1, what="resume")


def test_n_and_preset_restart_the_run(dash):
    pump(dash, lambda: float(readout(dash, "gv-time")) > 1.0, what="time to advance")
    gen = dash.session.buffer.latest().generation
    dash.controls.n.value = 8
    dash.controls.n.param.trigger("value_throttled")  # the browser sends it on release
    pump(dash, lambda: dash.session.buffer.latest().generation == gen + 1
         and readout(dash, "gv-n") == "8", what="restart with N = 8")
    dash.controls.preset.value = "(d) St' = 10, N = 15"
    pump(dash, lambda: readout(dash, "gv-n") == "15" and readout(dash, "gv-st") == "10",
         what="preset d")
    assert dash.controls.n.value == 15 and dash.controls.st.value == 10.0


def test_spectrum_appears_after_enough_samples(dash):
    dash.session.worker.set_speed_limit(None)
    pump(dash, lambda: dash.panels.spectrum_plot.n_updates > 0, timeout=60,
         what="a spectrum (256 samples)")
    res = dash._analysis
    assert res["n_used"] >= 256 and np.all(res["S"] >= 0)
    assert float(readout(dash, "gv-vbar")) == pytest.approx(1.0, abs=0.05)  # free draining


def test_bad_run_file_shows_a_message_and_the_app_keeps_working(dash, tmp_path):
    pump(dash, lambda: float(readout(dash, "gv-time")) > 0.5, what="time to advance")
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"this is not an HDF5 file")
    assert dash.open_run_file(str(bad)) is False
    assert "could not open the run file" in dash.message
    assert "not an HDF5 file" in dash.message
    assert dash.panels.alert.alert_type == "danger"
    # an upload through the file widget takes the same path
    dash.controls.upload.filename = "upload.h5"
    dash.controls.upload.value = b"\x89HDF\r\n\x1a\n broken"
    assert "upload.h5" in dash.message
    # the live run is still going and still shown
    t0 = float(readout(dash, "gv-time"))
    pump(dash, lambda: float(readout(dash, "gv-time")) > t0 + 0.5, what="time after the error")
    assert dash.replay is None
    # a good file still opens: save the live run, replay it, go back
    assert dash.save_run_file(str(tmp_path / "good.h5"))
    assert dash.open_run_file(str(tmp_path / "good.h5")) is True
    pump(dash, lambda: readout(dash, "gv-status") == "replay", what="replay")
    t_end = dash.controls.replay_t.end
    dash.controls.replay_t.value = dash.controls.replay_t.start
    pump(dash, lambda: float(readout(dash, "gv-time")) < t_end, what="replay time slider")
    pump(dash, lambda: dash._last_image_key is not None and dash._last_image_key[0] == "replay",
         what="a replayed particle frame")
    dash.leave_replay()
    pump(dash, lambda: readout(dash, "gv-status") in ("running", "paused"), what="live again")


def test_a_session_over_the_cap_says_so_and_starts_when_a_slot_frees():
    slots = SimSlots(1)
    a = Dashboard(slots=slots, args=dict(ARGS))
    b = Dashboard(slots=slots, args=dict(ARGS))
    try:
        assert a.session is not None and b.session is None
        assert "simulation slots are in use" in b.message
        b.update()
        assert b.session is None
        a.close()
        pump(b, lambda: b.session is not None, what="b to take the freed slot")
        assert "slots are in use" not in b.message
        pump(b, lambda: readout(b, "gv-status") == "running", what="b running")
    finally:
        a.close()
        b.close()
    assert slots.in_use == 0


def test_run_files_stay_inside_the_run_directory(tmp_path):
    inside = tmp_path / "runs"
    inside.mkdir()
    (tmp_path / "outside.h5").write_bytes(b"x")
    d = Dashboard(args=dict(ARGS), run_dir=inside)
    try:
        pump(d, lambda: readout(d, "gv-status") == "running", what="running")
        assert d.open_run_file("../outside.h5") is False
        assert "outside the run directory" in d.message
        assert d.save_run_file(str(tmp_path / "elsewhere.h5")) is False
        assert not (tmp_path / "elsewhere.h5").exists()
        assert d.save_run_file("mine.h5") is True  # relative: inside run_dir
        assert (inside / "mine.h5").exists()
        assert d.open_run_file("mine.h5") is True
    finally:
        d.close()


def test_hydro_menu_lists_the_core_levels_and_takes_a_hook(monkeypatch):
    import sim
    from app import choices

    monkeypatch.setitem(choices.HYDRO_CHOICES, "cheapest",
                        lambda p: p.replace(hydro="none", dt=0.05))
    assert choices.hydro_options() == list(sim.HYDRO_LEVELS) + ["auto", "cheapest"]
    d = Dashboard(args={"hydro": "cheapest", "n": "10"})
    try:
        assert d.controls.hydro.value == "cheapest"
        pump(d, lambda: readout(d, "gv-status") == "running", what="running")
        snap = d.session.buffer.latest()
        assert (snap.params.hydro, snap.params.dt) == ("none", 0.05)
        assert readout(d, "gv-hydro") == "none"
        d.controls.hydro.value = "rpy"
        pump(d, lambda: readout(d, "gv-hydro") == "rpy", what="restart with rpy")
        assert d.session.buffer.latest().params.dt == sim.SimParams().dt
    finally:
        d.close()


def test_auto_is_the_default_and_runs_the_measured_cheapest_settings():
    # the dashboard starts with `auto`, the cheapest measured
    # settings within 1 % on V-bar (granviz.fidelity), and shows them
    from granviz.fidelity import choose_settings

    d = Dashboard(args={"n": "12", "seed": "1"})
    try:
        assert d.controls.hydro.value == "auto"
        pump(d, lambda: readout(d, "gv-status") == "running", what="running")
        snap = d.session.buffer.latest()
        want = choose_settings(0.01, scene=snap.params).overrides
        got = {k: getattr(snap.params, k) for k in want}
        assert got == want
        assert (snap.params.n, snap.params.seed) == (12, 1)  # the scene is kept
        # the readout names what runs, e.g. "sd" with "r_lub 8, every 2, dt 0.3"
        assert readout(d, "gv-hydro") == want["hydro"]
        label = readout(d, "gv-hydro-u")
        assert f"r_lub {want['r_lub']:g}" in label and f"dt {want['dt']:g}" in label
    finally:
        d.close()


def test_history_sets_the_samples_a_tab_keeps():
    d = Dashboard(args=dict(ARGS), history=4096)
    try:
        d.update()  # starts the session
        assert d.session.buffer.max_samples == 4096
    finally:
        d.close()
    assert Dashboard(args=dict(ARGS)).history == 2 ** 17


def test_contact_menu_restarts_with_the_papers_stepping(dash):
    from app.choices import CONTACT_CHOICES

    assert list(CONTACT_CHOICES.values()) == list(__import__("sim").CONTACT_MODES)
    assert CONTACT_CHOICES[dash.controls.contact.value] == "exact"  # the default
    pump(dash, lambda: readout(dash, "gv-status") == "running", what="running")
    gen = dash.session.buffer.latest().generation
    dash.controls.contact.value = next(k for k, v in CONTACT_CHOICES.items() if v == "paper")
    pump(dash, lambda: dash.session.buffer.latest().generation == gen + 1
         and dash.session.buffer.latest().params.contact == "paper", what="restart, paper")
    assert "paper's stepping" in readout(dash, "gv-hydro-u")
    assert dash.session.buffer.latest().params.hydro == "none"  # the rest is kept


def test_long_pipe_preset_runs_in_its_cell_with_wide_slabs_and_wrapped_particles(dash):
    """The Lz = 1280 preset restarts the run in 6 x 2 x 1280 with N = 480: the N
    slider reaches it, the kymograph window widens, the spectrum's slabs are
    4 a (320 of them), and the particle panel takes the columns' width."""
    from granviz.render.particles import picture_size

    from app.widgets import PARTICLE_MAX_WIDTH, PARTICLE_SIZE

    pump(dash, lambda: float(readout(dash, "gv-time")) > 0.5, what="time to advance")
    gen = dash.session.buffer.latest().generation
    dash.controls.preset.value = "(b) in Lz = 1280, N = 480"
    pump(dash, lambda: (lambda s: s.generation > gen and s.status == "running"
                        and s.time > 1.0)(dash.session.buffer.latest()),
         timeout=60, what="the long pipe running")
    snap = dash.session.buffer.latest()
    assert snap.params.box == (6.0, 2.0, 1280.0) and snap.params.n == 480
    assert snap.params.hydro == "none"   # the menu's level is kept (ARGS)
    assert readout(dash, "gv-n") == "480" and dash.controls.n.end == 960
    assert dash.controls.window.value == "3000 a/U0"
    s = dash.session.buffer.samples(columns=("slab", "kymo"))
    assert s["slab"].shape[1] == 320 and s["kymo"].shape[1] == 320
    want = picture_size((6.0, 2.0, 1280.0), PARTICLE_SIZE[1], PARTICLE_SIZE[0],
                        PARTICLE_MAX_WIDTH)
    pump(dash, lambda: dash.panels.particles_model.width == want[0], timeout=30,
         what="a long-pipe particle image")
    assert want[0] > PARTICLE_SIZE[0]
    assert f'width="{want[0]}" height="{want[1]}"' in html.unescape(
        dash.panels.particles_model.text)
    # moving N makes it a custom run in the same pipe
    dash.controls.n.value = 400
    dash.controls.n.param.trigger("value_throttled")
    pump(dash, lambda: dash.session.buffer.latest().params.n == 400, what="N = 400")
    assert dash.session.buffer.latest().params.box == (6.0, 2.0, 1280.0)
    assert dash.controls.preset.value == "custom"
    # and the paper's run (b) brings the 80-a cell back
    dash.controls.preset.value = "(b) St' = 10, N = 30"
    pump(dash, lambda: dash.session.buffer.latest().params.box == (6.0, 2.0, 80.0)
         and dash.session.buffer.latest().status == "running", what="run (b)")
    assert dash.controls.n.end == 60 and dash.controls.window.value == "1000 a/U0"


def test_restitution_menu_restarts_the_run_with_the_rule(dash):
    pump(dash, lambda: float(readout(dash, "gv-time")) > 0.5, what="time to advance")
    assert dash.session.buffer.latest().params.restitution == "elastic"
    gen = dash.session.buffer.latest().generation
    dash.controls.restitution.value = "wet"
    pump(dash, lambda: (lambda s: s.generation > gen and s.status == "running")(
        dash.session.buffer.latest()), what="the restart")
    assert dash.session.buffer.latest().params.restitution == "wet"
    assert "Restitution changed" in dash.message
    # the rule sticks to the next restarts, until the menu changes it again
    dash.controls.seed.value = 5
    pump(dash, lambda: dash.session.buffer.latest().params.seed == 5, what="seed 5")
    assert dash.session.buffer.latest().params.restitution == "wet"


def test_header_shows_the_event_cap_count_always(dash):
    from dataclasses import replace

    pump(dash, lambda: float(readout(dash, "gv-time")) > 0.5, what="time to advance")
    assert readout(dash, "gv-cap") == "0"          # 0 is shown, not hidden
    dash.controls.pause.clicks += 1
    pump(dash, lambda: readout(dash, "gv-status") == "paused", what="pause")
    # a snapshot of a run whose steps hit the cap (the worker copies
    # Simulation.n_event_cap_hits into every snapshot)
    snap = dash.session.buffer.latest()
    dash.session.buffer.publish(replace(snap, n_event_cap_hits=7))
    pump(dash, lambda: readout(dash, "gv-cap") == "7", what="the count in the header")
