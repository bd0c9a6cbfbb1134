"""granviz/bench/ewald_numpy.py: the plain numpy twins against the fast paths.

The Ewald twin ``periodic_mobility_numpy`` is checked against the numba sum
in tests/sim/test_ewald.py; here the plain terminal velocities are checked
against :func:`sim.hydro.terminal_velocities` with the direct Ewald sum.
"""

import numpy as np
import pytest

from granviz.bench.ewald_numpy import periodic_mobility_numpy, plain_terminal_velocities
from sim import SimParams, Simulation
from sim.hydro import terminal_velocities

BOX = (6.0, 2.0, 32.0)


@pytest.fixture(scope="module")
def positions():
    # a settled configuration of 12 spheres: close pairs, no overlaps
    s = Simulation(SimParams.preset("b", n=12, box=BOX, seed=3))
    s.step(30)
    return s.positions


@pytest.mark.parametrize("hydro,tol", [
    # rpy: the same Ewald sum, written twice; differences are rounding
    ("rpy", 1e-12),
    # sd: sim.hydro interpolates a table of the smooth lubrication remainder
    # (sim.lubrication), the twin sums Jeffrey & Onishi's series; measured
    # 3e-8 to 5e-8 on seeds 0-3 of this configuration
    ("sd", 1e-6)])
def test_plain_terminal_velocities_match_the_fast_path(positions, hydro, tol):
    plain = plain_terminal_velocities(positions, BOX, hydro)
    fast = terminal_velocities(positions, BOX, hydro, tol=1e-10, r_lub=4.0, gap_min=1e-6,
                               method="direct")[:, [0, 2]]
    assert plain.shape == (12, 2)
    assert np.abs(plain - fast).max() < tol
    # hydrodynamics slow the spheres: every one settles slower than alone on average
    assert -plain[:, 1].mean() < 1.0


def test_lubrication_changes_the_plain_result(positions):
    rpy = plain_terminal_velocities(positions, BOX, "rpy")
    sd = plain_terminal_velocities(positions, BOX, "sd")
    assert np.abs(rpy - sd).max() > 1e-3


def test_bad_input_is_refused_in_one_line():
    with pytest.raises(ValueError, match="hydro must be 'rpy' or 'sd'"):
        plain_terminal_velocities(np.zeros((1, 3)), BOX, "none")
    with pytest.raises(ValueError, match="box"):
        periodic_mobility_numpy(np.zeros((1, 3)), (1.0, 2.0, 3.0))
