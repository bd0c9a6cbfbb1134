"""The stand-alone side of ``python -m app.measure``: replaying a window's steps."""

import time

import numpy as np
import pytest

from app.measure import replay_rate, standalone_rate
from granviz.runner import run_to_file
from sim import SimParams, Simulation


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("measure") / "run.h5"
    run_to_file(SimParams(st=10.0, n=12, hydro="rpy", seed=3), 6.0, path, progress=False)
    return path


def test_replay_reaches_the_state_of_the_same_steps(run_file):
    """The replay steps from the file's checkpoint (step 60) to k_end: the
    state it ends in is the run's own at k_end, so the timed steps are the
    dashboard window's very steps."""
    t0 = time.perf_counter()
    rate, sim = replay_rate(run_file, 90, 210, sample_every=3)
    elapsed = time.perf_counter() - t0
    # the 120 timed steps took no longer than the whole call (which also
    # loads the file and steps 5 + 30 untimed), and no less than a step of
    # 12 spheres can (a compiled rpy step takes well over 1 us)
    assert 120 / elapsed <= rate < 1e6
    assert sim.step_count == 210
    ref = Simulation(SimParams(st=10.0, n=12, hydro="rpy", seed=3))
    ref.step(210)
    assert np.array_equal(sim.get_state()["xz"], ref.get_state()["xz"])
    assert np.array_equal(sim.get_state()["v"], ref.get_state()["v"])


def test_replay_refuses_a_window_before_the_checkpoint(run_file):
    with pytest.raises(ValueError, match="checkpoint step 60 <= k_start 30"):
        replay_rate(run_file, 30, 90, sample_every=3)


def test_standalone_rate_runs_in_a_fresh_process(run_file):
    t0 = time.perf_counter()
    rate = standalone_rate(run_file, 60, 120, 3)
    elapsed = time.perf_counter() - t0
    # the 60 timed steps ran inside the child process's lifetime: a rate
    # that is not steps per second (or a failed child) cannot pass this
    assert 60 / elapsed <= rate < 1e6
