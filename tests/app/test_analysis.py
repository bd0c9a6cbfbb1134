"""The running analysis: the paper's quantities of the samples so far, and its thread."""

import numpy as np
import pytest

from app.analysis import MAX_SAMPLES, MIN_SAMPLES, AnalysisWorker, live_analysis
from app.buffer import SnapshotBuffer

from .waiting import wait_for


def _travelling_wave(n, lz=80.0, n_slabs=20, n_bins=80, speed=0.2, dt=0.3, seed=0):
    """Slab counts and kymograph of one density bump moving down at ``speed`` U0."""
    rng = np.random.default_rng(seed)
    t = dt * np.arange(n)
    z_bins = (np.arange(n_bins) + 0.5) * lz / n_bins
    centre = (40.0 - speed * t[:, None]) % lz
    d = np.abs(z_bins[None, :] - centre)
    d = np.minimum(d, lz - d)
    kymo = 0.2 + np.exp(-0.5 * (d / 3.0) ** 2) + 0.05 * rng.random((n, n_bins))
    slab = kymo.reshape(n, n_slabs, -1).sum(axis=2)
    v_bar = 0.3 + 0.01 * rng.standard_normal(n)
    return slab, kymo, v_bar


def test_too_few_samples_give_a_note_and_v_bar():
    slab, kymo, v_bar = _travelling_wave(MIN_SAMPLES - 1)
    res = live_analysis(slab, kymo, v_bar, 80.0, 0.3)
    assert res["S"] is None and res["n_used"] == 0
    assert f"spectrum after {MIN_SAMPLES} samples" in res["note"]
    assert res["V_bar"] == np.mean(v_bar)


def test_a_wave_of_known_speed_gives_its_speed_and_a_power_of_two_spectrum():
    slab, kymo, v_bar = _travelling_wave(5000, speed=0.2)
    res = live_analysis(slab, kymo, v_bar, 80.0, 0.3)
    assert res["n_used"] == 4096  # the largest power of two held
    assert len(res["S"]) == len(res["f_over_f0"]) > 100
    # V_c of a bump moving down at 0.2 U0, from the kymograph (measured
    # 0.199995 here, 0.500002 for a bump at 0.5 U0)
    assert abs(res["V_c"] - 0.2) < 1e-3
    assert abs(res["V_bar"] - 0.3) < 0.002
    # f_c = V_c / Lz and f_s = V-bar / 4 a, whatever f0 is
    assert res["f_s_over_f0"] / res["f_c_over_f0"] == pytest.approx(
        (res["V_bar"] / 4.0) / (res["V_c"] / 80.0), rel=1e-9)


def test_at_most_the_papers_record_length_is_used():
    slab, kymo, v_bar = _travelling_wave(MAX_SAMPLES + 3000)
    assert live_analysis(slab, kymo, v_bar, 80.0, 0.3)["n_used"] == MAX_SAMPLES


def test_the_thread_analyses_submitted_samples_and_stops():
    buf = SnapshotBuffer()
    w = AnalysisWorker(buf).start()
    try:
        slab, kymo, v_bar = _travelling_wave(600)
        key = w.submit(slab, kymo, v_bar, 80.0, 0.3, 4.0)
        got = wait_for(lambda: (lambda x: x if x is not None and x[0] == key else None)(
            w.latest()), what="the analysis of the submitted samples")
        assert got[1]["n_used"] == 512
    finally:
        assert w.stop(timeout=10)
    assert not w.thread.is_alive()
