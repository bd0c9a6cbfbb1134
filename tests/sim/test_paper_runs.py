"""Long runs of the paper's settings (Table I): no overlap past the deferred rests' bound, ever.

Marked ``validate`` (HOOMD's habit for long statistical runs); they still
run in CI: ~20 000 steps each.
"""


import numpy as np
import pytest

from sim import SimParams, Simulation


@pytest.mark.validate
@pytest.mark.parametrize("preset, rest_overlap", [("a", None), ("b", None), ("c", None),
                                                  ("d", None), ("b", 0.0)])
def test_no_overlap_over_long_paper_runs(preset, rest_overlap):
    p = SimParams.preset(preset, rest_overlap=rest_overlap)
    s = Simulation(p)
    s.check_overlaps = True  # check after every step: it must find nothing to repair
    worst = np.inf
    while s.time < 1000.0:
        s.step(200)
        worst = min(worst, s.min_gap())
    # no overlap deeper than 1e-9, ever, but for deferred rests, which stay
    # within their bound (checked after every step inside the sweep, and
    # here every 200 steps from outside)
    bound = 1e-9 if preset == "a" else p.rest_overlap + 1e-9
    assert s.max_overlap < bound
    assert worst > -bound
    assert s.n_repairs == 0
    assert np.all(np.isfinite(s.velocities))
    # the spheres fall: hindered settling between 0.1 and 1 U0
    assert 0.1 < -np.mean(s.velocities[:, 2]) < 1.0


@pytest.mark.validate
def test_ballistic_run_e_conserves_energy():
    s = Simulation(SimParams.preset("e"))
    s.check_overlaps = True
    ke0 = np.sum(s.velocities ** 2)
    mom0 = s.velocities.sum(axis=0)
    s.run(2000.0)
    assert s.n_collisions > 100
    assert abs(np.sum(s.velocities ** 2) / ke0 - 1) < 1e-11
    assert np.max(np.abs(s.velocities.sum(axis=0) - mom0)) < 1e-11
    assert s.max_overlap < 1e-9
