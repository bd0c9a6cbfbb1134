"""The simulation thread: chunks of samples, one history row per sample, commands."""

import numpy as np

from app.buffer import SnapshotBuffer
from app.worker import GRID, SimWorker, params_summary
from sim import SimParams

from .waiting import wait_for

FAST = SimParams(st=10.0, n=12, hydro="none", seed=3)


def test_worker_records_every_sample_of_its_chunks():
    """The worker steps in chunks of samples (one compiled call each); its
    history is still one row per sample, in order, and equals a plain loop
    of ``step(sample_every)`` (positions of the stored frames, v-bar, the
    collision count)."""
    from sim import Simulation

    params = SimParams(st=10.0, n=12, hydro="rpy", seed=8)
    buf = SnapshotBuffer()
    w = SimWorker(buf, params).start()
    try:
        wait_for(lambda: (lambda x: x is not None and x.time >= 60.0)(buf.latest()),
                 what="t >= 60")
        w.pause()
        wait_for(lambda: buf.latest().status == "paused", what="pause")
        chunk = w._chunk
    finally:
        w.stop()
    s = buf.samples()
    fr = buf.frames()
    n = len(s["index"])
    assert chunk > 1  # the chunks really held several samples
    assert np.array_equal(s["index"], np.arange(n))
    assert np.array_equal(s["step"], 3 * np.arange(n))  # dt 0.1, a sample every 0.3
    assert np.allclose(s["time"], 0.3 * np.arange(n))
    pe = round(GRID.position_every / GRID.dt_sample)
    assert np.array_equal(fr["index"], np.arange(0, n, pe))
    ref = Simulation(params)
    vb, nc, pos = [], [], []
    for i in range(n):
        if i:
            ref.step(3)
        vb.append(-ref.velocities[:, 2].sum() / params.n)
        nc.append(ref.n_collisions)
        if i % pe == 0:
            pos.append(ref.positions)
    assert np.array_equal(fr["positions"], np.array(pos))
    assert np.allclose(s["v_bar"], vb, rtol=0, atol=1e-15)
    assert np.array_equal(s["n_collisions"], nc)
    assert nc[-1] > 0


def test_a_failing_recorder_shows_an_error_and_the_thread_ends():
    """If the recorder thread cannot make history rows, the run stops with
    an error status saying so (not a silent gap), and no thread is left."""
    class Broken(SimWorker):
        @staticmethod
        def _rows(pending, plan, lz):
            if pending and pending[0][0] > 0:  # the first queued sample's number
                raise RuntimeError("disk on fire")
            return SimWorker._rows(pending, plan, lz)

    buf = SnapshotBuffer()
    w = Broken(buf, FAST).start()
    try:
        snap = wait_for(lambda: (lambda x: x if x is not None and x.status == "error"
                                 else None)(buf.latest()), what="an error snapshot")
        assert "recording the samples failed" in snap.message
        assert "disk on fire" in snap.message
    finally:
        assert w.stop(timeout=10)
    assert not any(t.is_alive() for t in w.threads)



def test_speed_limit_holds_the_simulated_time_per_second():
    """At 20 a/U0 per wall second the run advances by about that much: the
    worker waits between chunks (on its command queue)."""
    import time

    buf = SnapshotBuffer()
    w = SimWorker(buf, FAST, speed_limit=20.0).start()
    try:
        a = wait_for(lambda: (lambda x: x if x is not None and x.status == "running"
                              and x.time > 1.0 else None)(buf.latest()), what="running")
        t0 = time.monotonic()
        time.sleep(2.0)
        b = buf.latest()
        rate = (b.time - a.time) / (time.monotonic() - t0)
    finally:
        w.stop()
    # a free-draining run of 12 spheres, unthrottled, goes at thousands of
    # a/U0 per s; the limit gives 20, less what a busy machine loses (and
    # the last publication lags by up to publish_interval = 0.05 s)
    assert 10.0 < rate < 25.0


def test_pause_stops_time_and_a_restart_starts_a_new_generation():
    buf = SnapshotBuffer()
    w = SimWorker(buf, FAST).start()
    try:
        first = wait_for(lambda: (lambda x: x if x is not None and x.status == "running"
                                  and x.time > 1.0 else None)(buf.latest()), what="running")
        w.pause()
        p = wait_for(lambda: (lambda x: x if x.status == "paused" else None)(buf.latest()),
                     what="paused")
        import time
        time.sleep(0.3)
        assert buf.latest().time == p.time
        w.restart(FAST.replace(n=5, seed=4), paused=False)
        snap = wait_for(lambda: (lambda x: x if x.generation > first.generation
                                 and x.status == "running" else None)(buf.latest()),
                        what="the new run")
        assert snap.params.n == 5 and len(snap.positions) == 5
        assert buf.samples()["index"][0] == 0  # the history starts again
    finally:
        assert w.stop(timeout=10)
    assert not any(t.is_alive() for t in w.threads)


def test_params_summary_names_every_choice():
    line = params_summary(SimParams(st=float("inf"), n=7, hydro="rpy", wall=True, seed=2))
    assert line == "St' = inf, N = 7, hydro = rpy, wall = on, seed = 2"


def test_a_slow_recorder_holds_the_simulation_back_instead_of_queueing_without_bound():
    """When the recorder falls behind, the simulation thread waits for it:
    the queue of raw samples stays bounded and no sample is lost."""
    import time

    from app.worker import MAX_BACKLOG

    class Slow(SimWorker):
        @staticmethod
        def _rows(pending, pending_frames, lz):
            time.sleep(0.2)  # 4x the publish interval: the queue would grow
            return SimWorker._rows(pending, pending_frames, lz)

    buf = SnapshotBuffer()
    w = Slow(buf, FAST).start()
    most = 0
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 12.0:
            most = max(most, w._recorder.backlog())
            time.sleep(0.01)
        w.pause()
        wait_for(lambda: buf.latest() is not None and buf.latest().status == "paused",
                 timeout=60, what="pause")
    finally:
        assert w.stop(timeout=60)
    assert MAX_BACKLOG // 2 < most <= MAX_BACKLOG + 1  # it did fill, up to the bound
    idx = buf.samples()["index"]
    assert np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx)))  # no gap
    assert idx[-1] == buf.latest().n_samples - 1                      # none left behind


def test_the_sampling_grid_follows_the_pipe():
    from app.worker import MAX_KYMO_BINS, grid_for

    assert grid_for(80.0) == GRID
    # slabs of 4 a (Ichiki 1995: 20 in 80 a), bins of 1 a up to MAX_KYMO_BINS,
    # frames every 1.5 a/U0 per 80 a
    assert (grid_for(320.0).n_slabs, grid_for(320.0).n_bins) == (80, 320)
    g = grid_for(1280.0)
    assert (g.n_slabs, g.n_bins, g.position_every) == (320, MAX_KYMO_BINS, 24.0)
    assert g.dt_sample == GRID.dt_sample


def test_snapshots_carry_the_event_cap_count():
    buf = SnapshotBuffer()
    w = SimWorker(buf, FAST).start()
    try:
        snap = wait_for(lambda: (lambda x: x if x is not None and x.time > 1.0 else None)(
            buf.latest()), what="t > 1")
    finally:
        w.stop()
    assert snap.n_event_cap_hits == 0 and snap.n_collisions >= 0
