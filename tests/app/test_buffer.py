"""The snapshot buffer between a simulation thread and its session."""

import threading

import numpy as np
import pytest

from app.buffer import Snapshot, SnapshotBuffer

N, N_SLABS, N_BINS = 5, 4, 8


def _rows(lo, hi):
    """Sample rows lo..hi-1 whose every value encodes the sample index."""
    i = np.arange(lo, hi)
    return {"index": i, "step": 3 * i, "time": 0.3 * i,
            "slab": np.repeat(i[:, None], N_SLABS, axis=1).astype(np.float32),
            "kymo": np.repeat(i[:, None], N_BINS, axis=1).astype(np.float32),
            "v_bar": 0.001 * i, "n_collisions": 2 * i}


def _frames(idx):
    idx = np.asarray(idx)
    pos = np.repeat(idx[:, None, None], N, axis=1).repeat(3, axis=2).astype(float)
    return {"index": idx, "step": 3 * idx, "time": 0.3 * idx, "positions": pos,
            "velocities": -pos}


def _snap(i):
    p = np.full((N, 3), float(i))
    return Snapshot(status="running", time=0.3 * i, step_count=3 * i, positions=p,
                    velocities=-p, n_samples=i + 1)


def test_concurrent_writer_and_readers_see_whole_consistent_data():
    buf = SnapshotBuffer(max_samples=2 ** 16)
    buf.reset(1, N, N_SLABS, N_BINS)
    n_batches, batch = 400, 7
    errors, seen = [], []
    done = threading.Event()
    read_up_to = threading.Condition()

    def writer():
        for b in range(n_batches):
            lo, hi = b * batch, (b + 1) * batch
            fr = [k for k in range(lo, hi) if k % 5 == 0]
            snap = buf.publish(_snap(hi - 1), _rows(lo, hi), _frames(fr))
            if b % 40 == 0:
                # now and then let a reader catch up, so that reads certainly
                # interleave with writes; in between the writer runs freely
                with read_up_to:
                    read_up_to.wait_for(lambda: max(seen, default=-1) >= snap.version
                                        or errors, timeout=10)
        done.set()

    def reader():
        last_version = -1
        while not done.is_set() or last_version < buf.version:
            snap = buf.wait(last_version, timeout=0.5)
            if snap is None:
                continue
            try:
                assert snap.version >= last_version
                last_version = snap.version
                # a snapshot is never torn: all its arrays belong to one instant
                i = snap.n_samples - 1
                assert np.all(snap.positions == i) and np.all(snap.velocities == -i)
                assert snap.step_count == 3 * i
                s = buf.samples(last=50)
                idx = s["index"]
                assert np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx)))
                assert np.all(s["slab"] == idx[:, None]) and np.all(s["kymo"] == idx[:, None])
                np.testing.assert_allclose(s["time"], 0.3 * idx)
                # the history already holds every sample the snapshot counts
                assert idx[-1] >= i
                f = buf.frames(last=3)
                assert np.all(f["positions"] == f["index"][:, None, None])
                with read_up_to:
                    seen.append(snap.version)
                    read_up_to.notify_all()
            except AssertionError as exc:  # pragma: no cover - reported below
                errors.append(exc)
                return

    threads = [threading.Thread(target=writer)] + [threading.Thread(target=reader)
                                                   for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors, errors[0]
    assert all(not t.is_alive() for t in threads)
    n, nf, first = buf.counts()
    assert (n, first) == (n_batches * batch, 0)
    assert nf == len(range(0, n_batches * batch, 5))
    assert len(set(seen)) >= n_batches // 40  # reads interleaved with the writes


def test_copies_do_not_change_when_the_writer_goes_on():
    buf = SnapshotBuffer()
    buf.reset(1, N, N_SLABS, N_BINS)
    buf.publish(_snap(9), _rows(0, 10))
    got = buf.samples()
    buf.publish(_snap(2000), _rows(10, 2000))  # forces the columns to grow
    assert np.array_equal(got["index"], np.arange(10))
    assert np.all(got["slab"] == np.arange(10)[:, None])


def test_full_history_drops_oldest_quarter_and_matching_frames():
    buf = SnapshotBuffer(max_samples=64)
    buf.reset(1, N, N_SLABS, N_BINS)
    buf.publish(_snap(59), _rows(0, 60), _frames(range(0, 60, 5)))
    buf.publish(_snap(69), _rows(60, 70), _frames(range(60, 70, 5)))
    n, nf, first = buf.counts()
    # 70 > 64 rows: keep 3/4 * 64 = 48, the newest
    assert (n, first) == (48, 22)
    s = buf.samples()
    assert np.array_equal(s["index"], np.arange(22, 70))
    assert s["n_dropped"] == 22
    f = buf.frames()
    assert f["index"][0] == 25 and f["index"][-1] == 65
    # readers address rows by absolute index
    assert np.array_equal(buf.samples(since=60, upto=65)["index"], np.arange(60, 65))


def test_a_full_history_never_allocates_more_rows_than_it_keeps():
    """Appending past max_samples drops first: the table stays at max_samples
    rows (growing by doubling, then appending, held twice that for good)."""
    buf = SnapshotBuffer(max_samples=4096)
    buf.reset(1, N, N_SLABS, N_BINS)
    row_bytes = sum(a.itemsize * (a.size // len(a)) for k, a in _rows(0, 1).items())
    for lo in range(0, 20000, 500):
        buf.publish(_snap(lo + 499), _rows(lo, lo + 500))
        n, _, first = buf.counts()
        assert n <= 4096
    assert first + n == 20000
    assert buf.samples()["index"][-1] == 19999
    frame_bytes = buf.nbytes() - 4096 * row_bytes
    assert 0 <= frame_bytes <= 1024 * (8 * 3 + 2 * N * 3 * 8)
    # a batch larger than the rows kept keeps its own newest rows
    buf.publish(_snap(29999), _rows(20000, 30000))
    s = buf.samples()
    assert np.array_equal(s["index"], np.arange(30000 - 3072, 30000))
    assert buf.nbytes() - frame_bytes == 4096 * row_bytes


def test_reset_starts_an_empty_history_and_wait_times_out():
    buf = SnapshotBuffer()
    buf.reset(1, N, N_SLABS, N_BINS)
    buf.publish(_snap(4), _rows(0, 5))
    v = buf.version
    buf.reset(2, N, N_SLABS, N_BINS)
    assert buf.version == v + 1
    assert buf.counts() == (0, 0, 0)
    assert buf.samples()["generation"] == 2
    assert buf.wait(buf.version, timeout=0.05) is buf.latest()


def test_max_samples_is_checked():
    with pytest.raises(ValueError, match="max_samples"):
        SnapshotBuffer(max_samples=3)


def test_wide_rows_of_a_long_pipe_keep_the_same_bytes(monkeypatch):
    import app.buffer
    from app.buffer import MIN_WIDE_ROWS, row_limit

    # 2**17 rows of 20 slabs + 80 bins (440 bytes) hold 57.7 MB; rows of 320 + 320
    # (2600 bytes) fit 22 181 in that, raised to two spectra of 16384
    assert row_limit(2 ** 17, 20, 80) == 2 ** 17
    assert row_limit(2 ** 17, 80, 320) == 2 ** 17 * 440 // 1640
    assert row_limit(2 ** 17, 320, 320) == MIN_WIDE_ROWS == 32768
    assert row_limit(2 ** 22, 320, 320) == 2 ** 22 * 440 // 2600
    assert row_limit(100, 320, 320) == 100            # small caps stay as asked
    # the buffer keeps that many rows of a wide run (a small floor here, so
    # that the test fills it with a few MB)
    monkeypatch.setattr(app.buffer, "MIN_WIDE_ROWS", 64)
    buf = SnapshotBuffer(max_samples=4096)
    limit = 4096 * 440 // 2600
    buf.reset(1, N, 320, 320)
    i = np.arange(1000)
    buf.publish(_snap(999), {"index": i, "step": 3 * i, "time": 0.3 * i,
                             "slab": np.zeros((1000, 320), np.float32),
                             "kymo": np.zeros((1000, 320), np.float32),
                             "v_bar": np.zeros(1000), "n_collisions": 2 * i})
    n, _, first = buf.counts()
    assert n == 3 * limit // 4 and first == 1000 - n
    # narrow rows keep max_samples again after a reset
    buf.reset(2, N, N_SLABS, N_BINS)
    buf.publish(_snap(999), _rows(0, 1000))
    assert buf.counts()[0] == 1000
