"""Session machinery: threads, the simulation cap, live St', restarts, saving."""

import sys
import threading

import numpy as np
import pytest

from app.session import DashboardSession, SimSlots
from sim import SimParams

from .waiting import running_snapshot, wait_for

FAST = SimParams(st=10.0, n=12, hydro="none", seed=3)


def test_start_stop_20_times_leaves_no_thread_behind():
    before = set(threading.enumerate())
    slots = SimSlots(1)
    for k in range(20):
        s = DashboardSession(FAST.replace(seed=k), slots, window_size=(64, 160))
        s.start()
        assert slots.in_use == 1
        running_snapshot(s, t_min=0.3)
        if k in (0, 19):
            wait_for(s.render.latest, what="a rendered frame")
        assert s.stop(timeout=10)
        assert not any(t.is_alive() for t in s.threads())
        assert slots.in_use == 0
    assert set(threading.enumerate()) == before


def test_cap_refuses_a_session_until_a_slot_is_free():
    slots = SimSlots(1)
    a = DashboardSession(FAST, slots, window_size=(64, 160)).start()
    b = DashboardSession(FAST, slots, window_size=(64, 160))
    with pytest.raises(RuntimeError, match="all 1 simulation slots are in use"):
        b.start()
    a.stop()
    b.start()
    assert slots.status()["running"] == 1
    b.stop()
    assert slots.in_use == 0


def test_st_applies_live_and_n_restarts():
    s = DashboardSession(FAST, window_size=(64, 160)).start()
    try:
        snap = running_snapshot(s, t_min=3.0)
        gen = snap.generation
        s.worker.set_st(100.0)
        snap = wait_for(lambda: (lambda x: x if x.st == 100.0 else None)(s.buffer.latest()),
                        what="St' = 100 in a snapshot")
        # same run (no restart), the spectrum segment starts at the change
        assert snap.generation == gen and snap.segment_start > 0
        t_change = snap.time
        snap = running_snapshot(s, t_min=t_change + 3.0)
        assert snap.st == 100.0 and snap.generation == gen
        s.worker.restart(FAST.replace(n=7))
        snap = wait_for(lambda: (lambda x: x if x.generation == gen + 1 and
                                 x.status == "running" else None)(s.buffer.latest()),
                        what="the restarted run")
        assert snap.positions.shape == (7, 3)
        assert snap.time < t_change
    finally:
        s.stop()


def test_bad_parameters_show_an_error_and_a_restart_recovers():
    s = DashboardSession(FAST.replace(n=400), window_size=(64, 160)).start()
    try:
        snap = wait_for(lambda: (lambda x: x if x is not None and x.status == "error"
                                 else None)(s.buffer.latest()), what="the error state")
        assert "cannot start" in snap.message
        s.worker.restart(FAST)
        running_snapshot(s, t_min=0.3)
    finally:
        s.stop()


def test_saved_run_is_the_standalone_run_and_resumes(tmp_path):
    """A run saved from the dashboard equals ``run_to_file`` of the same
    parameters to the same time (bitwise) and continues with ``--resume``."""
    from granviz.runs.runfile import open_run
    from granviz.runs.runner import run_to_file

    params = SimParams(st=10.0, n=12, hydro="rpy", seed=5)
    s = DashboardSession(params, window_size=(64, 160)).start()
    try:
        running_snapshot(s, t_min=20.0)
        s.worker.pause()
        wait_for(lambda: s.buffer.latest().status == "paused", what="pause")
        line = s.save(tmp_path / "live.h5")
    finally:
        s.stop()
    assert "saved" in line
    with open_run(tmp_path / "live.h5") as rf:
        t_saved = float(rf.sample_times[-1])
        live_pos = rf.positions
        live_slab = rf.slab_density
        n_samples = rf.n_samples
    assert n_samples == round(t_saved / 0.3) + 1
    run_to_file(params, t_saved, tmp_path / "ref.h5", progress=False)
    with open_run(tmp_path / "ref.h5") as rf:
        assert np.array_equal(rf.positions, live_pos)
        assert np.array_equal(rf.slab_density, live_slab)
    res = run_to_file(None, t_saved + 3.0, tmp_path / "live.h5", resume=True, progress=False)
    assert res.resumed_from == pytest.approx(t_saved)
    assert res.n_samples == n_samples + 10


@pytest.mark.skipif(not sys.platform.startswith("linux"),
                    reason="per-thread nice values exist on Linux only")
def test_presentation_threads_yield_to_the_simulation():
    """The analysis thread runs PRESENTATION_NICE nice levels and the render
    thread RENDER_NICE below the simulation thread, which keeps the
    process's priority."""
    import os

    from app.threads import PRESENTATION_NICE, RENDER_NICE, thread_nice

    base = os.getpriority(os.PRIO_PROCESS, 0)
    s = DashboardSession(FAST, window_size=(64, 160)).start()
    try:
        running_snapshot(s, t_min=0.3)
        wait_for(s.render.latest, what="a rendered frame")
        nice = {t.name: thread_nice(t.native_id) for t in s.threads()}
    finally:
        s.stop()
    assert nice["granviz-sim"] == base
    assert nice["granviz-render"] == min(19, base + RENDER_NICE) > base
    assert nice["granviz-analysis"] == min(19, base + PRESENTATION_NICE)
