"""A run file's data for the dashboard's replay."""

import numpy as np
import pytest

from app.replay import load_replay
from sim import SimParams


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    from granviz.runs.runner import run_to_file

    path = tmp_path_factory.mktemp("replay") / "run.h5"
    run_to_file(SimParams(st=10.0, n=6, hydro="none", seed=1), 9.0, path, progress=False)
    return path


def test_replay_data_holds_the_run_and_finds_frames_and_samples(run_file):
    r = load_replay(run_file, label="mine")
    assert r.label == "mine" and r.params.n == 6
    assert np.allclose(r.times, 0.3 * np.arange(31))           # t = 0 .. 9 every 0.3
    assert np.allclose(r.frame_times, 1.5 * np.arange(7))      # a frame every 1.5
    assert r.positions.shape == (7, 6, 3) and r.kymo.shape == (31, 80)
    assert r.slab_height == 4.0 and r.frame_step == 1.5
    assert r.frame_index(3.0) == 2 and r.frame_index(3.1) == 2  # the last at or before
    assert r.frame_index(-5.0) == 0 and r.frame_index(99.0) == 6
    assert r.sample_end(3.0) == 11 and r.times[r.sample_end(3.0) - 1] == pytest.approx(3.0)


def test_a_file_that_is_no_run_file_is_refused(tmp_path):
    from granviz.runs.runfile import RunFileError

    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not an HDF5 file")
    with pytest.raises(RunFileError):
        load_replay(bad)


def test_a_file_with_a_kymograph_every_few_samples_is_refused(tmp_path):
    from granviz.runs.runfile import RunFileError
    from granviz.runs.runner import run_to_file
    from granviz.runs.sampling import SamplingGrid

    path = tmp_path / "long_pipe.h5"
    run_to_file(SimParams(st=10.0, n=6, hydro="none", seed=1), 9.0, path, progress=False,
                grid=SamplingGrid(kymograph_every=1.2))
    with pytest.raises(RunFileError, match="every 4 samples; replay needs one at every"):
        load_replay(path)
