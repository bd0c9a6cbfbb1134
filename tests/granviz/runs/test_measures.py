"""The measures of one run file (granviz.runs.measures)."""

import numpy as np
import pytest

from granviz.runs.measures import measure_run


def test_measure_run_on_a_real_run_file(tmp_path):
    from granviz.runs.runner import run_to_file
    from sim import SimParams

    p = SimParams(st=10.0, n=30, hydro="none", seed=3)
    path = tmp_path / "run.h5"
    run_to_file(p, 60.0, path, position_every=3.0, progress=False)
    m = measure_run(path)
    assert m["n_frames"] == 11 and m["t_start"] == pytest.approx(30.0)
    assert 1 / 30 <= m["largest_cluster_fraction"] <= 1.0
    # free draining: every sphere falls at 1 between collisions
    assert m["v_bar"] == pytest.approx(1.0, abs=0.05)
    assert m["collision_rate"] >= 0.0 and m["overlap"]["max"] < 1e-6
    assert m["contact"] == "exact"
    with pytest.raises(ValueError, match="needs at least 2"):
        measure_run(path, t_start=59.0)
    # a window that ends before the file: frames 30, 33, ..., 45 (every 3 a/U0)
    w = measure_run(path, t_start=30.0, t_end=45.0)
    assert w["n_frames"] == 6 and w["t_last"] == pytest.approx(45.0)
    np.testing.assert_array_equal(w["largest_cluster_fraction_series"],
                                  m["largest_cluster_fraction_series"][:6])
    with pytest.raises(ValueError, match="to t = 31"):
        measure_run(path, t_start=30.0, t_end=31.0)


def test_measure_run_with_a_wall_leaves_the_wall_out_of_the_clusters(tmp_path):
    from granviz.runs.runfile import open_run
    from granviz.runs.runner import run_to_file
    from sim import SimParams

    p = SimParams(st=10.0, n=20, hydro="none", wall=True, seed=1)
    path = tmp_path / "wall.h5"
    run_to_file(p, 30.0, path, position_every=3.0, progress=False)
    with open_run(path) as rf:
        wall = rf.wall_positions
    # the 40 touching wall spheres would form one cluster of 40 on their own
    assert wall.shape == (40, 3)
    m = measure_run(path)
    # fractions of the 20 mobile spheres (with the wall counted they would be
    # multiples of 1/60, and at least 40/60)
    k = m["largest_cluster_fraction_series"] * 20
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    assert m["largest_cluster_fraction"] < 40 / 60
    assert m["overlap"]["max"] < 1e-6  # wall pairs are checked as well
