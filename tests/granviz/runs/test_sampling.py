"""The sampling grid (granviz.runs.sampling)."""

import math

import numpy as np
import pytest

from granviz.analysis.density import kymograph, slab_density
from granviz.runs.sampling import SamplingGrid, sample_rows, sampling_plan
from sim import SimParams, Simulation


def test_sampling_plan_needs_dt_to_divide_the_sampling_interval():
    plan = sampling_plan(0.05, 0.3, position_every=1.5, flush_every=30.0)
    assert (plan.sample_every, plan.position_every, plan.flush_every) == (6, 5, 100)
    with pytest.raises(ValueError, match=r"dt = 0.07 does not divide .* 0.06 or 0.075"):
        sampling_plan(0.07, 0.3)
    with pytest.raises(ValueError, match="position_every"):
        sampling_plan(0.05, 0.3, position_every=1.0)


def test_grid_defaults_are_the_papers_and_bad_fields_are_named():
    g = SamplingGrid()
    # Ichiki (1995): sampling 0.3 a/U0, 20 slabs of height 4 in the 80-a cell
    assert (g.dt_sample, g.n_slabs, g.n_bins) == (0.3, 20, 80)
    assert g.plan(0.1).sample_every == 3 and g.plan(0.1).position_every == 5
    for field, bad in (("dt_sample", 0.0), ("n_slabs", 0), ("n_bins", 2.5),
                       ("slab_rule", "mass"), ("flush_every", math.inf), ("max_chunk", True)):
        with pytest.raises(ValueError, match=rf"SamplingGrid\.{field}"):
            SamplingGrid(**{field: bad})
    assert g.replace(n_slabs=40).n_slabs == 40 and g.n_slabs == 20


def test_sample_rows_are_the_rows_of_one_sample_at_a_time():
    sim = Simulation(SimParams.preset("b", hydro="rpy"))
    grid = SamplingGrid(position_every=0.6)
    plan = grid.plan(sim.params.dt)
    res = sim.step_sampled(7, plan.sample_every)
    pos, vel = res.positions, res.velocities
    rows = sample_rows(pos[:, :, 2], vel[:, :, 2], res.step, res.n_collisions, 1,
                       grid, plan, 80.0, pos, vel)
    assert len(rows) == 7 and list(rows.index) == list(range(1, 8))
    np.testing.assert_array_equal(rows.time, np.arange(1, 8) * 0.3)
    for j in range(7):
        np.testing.assert_array_equal(rows.slab[j], slab_density(pos[j, :, 2], 80.0, 20, "count"))
        np.testing.assert_array_equal(rows.kymo[j], kymograph(pos[j:j + 1, :, 2], 80.0, 80,
                                                              "volume")[0])
        assert rows.v_bar[j] == -float(np.mean(vel[j, :, 2]))
    # frames every 0.6 a/U0 = every 2nd sample: samples 2, 4, 6
    assert list(rows.index[rows.frame_rows]) == [2, 4, 6]
    np.testing.assert_array_equal(rows.positions[1], pos[3])


def test_grid_from_run_file_attributes():
    sm = {"dt_sample": 0.3, "sample_every": 3, "position_every": 5, "n_slabs": 40,
          "n_bins": 160, "slab_rule": "volume", "kymograph_rule": "count"}
    g = SamplingGrid.from_run_file(sm)
    assert (g.n_slabs, g.n_bins, g.slab_rule, g.kymograph_rule) == (40, 160, "volume", "count")
    assert g.position_every == pytest.approx(1.5) and g.plan(0.1).position_every == 5
