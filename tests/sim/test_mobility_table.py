"""Fast path: tabulated periodic pair mobility against the direct Ewald sum."""

import numpy as np
import pytest

from sim import ewald
from sim.hydro import HydroModel
from sim.mobility import MobilityTable, inplane_from_full, table_error
from sim.placement import random_placement

BOX = (6.0, 2.0, 80.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_table_pair_blocks_within_1e6_of_direct_ewald(seed):
    # the table's stated bound: default max relative error of a pair block <= 1e-6
    # (measured 8.6e-8 at spacing 0.1 in the 6 x 2 x 80 cell)
    xz = random_placement(30, BOX, seed)
    assert table_error(BOX, xz, tol=1e-10, spacing=0.1) < 1e-6


def test_table_error_falls_like_h4():
    xz = random_placement(30, BOX, 3)
    e1 = table_error(BOX, xz, tol=1e-12, spacing=0.2)
    e2 = table_error(BOX, xz, tol=1e-12, spacing=0.1)
    assert 8.0 < e1 / e2 < 32.0  # cubic interpolation: ratio 16 in theory


def test_near_contact_and_boundary_pairs():
    # pairs at contact, across the periodic boundary, and at the table edges
    xz = np.array([[0.1, 0.1], [5.9, 79.9], [2.1, 79.9], [3.0, 40.0], [3.0, 42.000001],
                   [0.0, 20.0], [3.0, 20.0]])
    assert table_error(BOX, xz, tol=1e-12, spacing=0.1) < 1e-6


def test_other_cells_and_self_mobility():
    box = (8.0, 2.0, 30.0)
    xz = random_placement(12, box, 4)
    assert table_error(box, xz, tol=1e-10, spacing=0.1) < 1e-6
    tab = MobilityTable(box, 1e-10, 0.1)
    s = ewald.periodic_self_tensor(box, 1e-10)
    assert tab.self_xx == s[0, 0] and tab.self_zz == s[2, 2]
    assert s[0, 0] != s[2, 2]  # anisotropic cell


def test_model_mobility_matches_inplane_block_of_full_ewald():
    xz = random_placement(20, BOX, 6)
    m_fast = HydroModel(BOX, "rpy", 20).mobility(xz)
    pos = np.column_stack([xz[:, 0], np.zeros(20), xz[:, 1]])
    m_dir = inplane_from_full(ewald.periodic_mobility(pos, BOX, tol=1e-10))
    # entries reach ~10 (the xx self term of this narrow cell): relative bound
    assert np.max(np.abs(m_fast - m_dir)) < 1e-7 * np.max(np.abs(m_dir))
    np.testing.assert_array_equal(m_fast, m_fast.T)


@pytest.mark.parametrize("box", [(6.0, 2.0, 80.0), (3.0, 2.0, 30.0)])
def test_rpy_settling_kernel_equals_mobility_times_force(box):
    # the unrolled settling kernel against M F with the assembled matrix,
    # for a cell where only the minimum image can overlap and one (Lx = 3)
    # where the general path is taken
    from sim.mobility import mobility_table, rpy_settling_velocity
    xz = random_placement(10, box, 8)
    xz[1] = xz[0] + [0.0, 1.5]  # an overlapping pair: the RPY overlap form
    xz[1, 1] %= box[2]
    tab = mobility_table(box, 1e-10, 0.1)
    m = HydroModel(box, "rpy", 10).mobility(xz)
    f = np.zeros(20)
    f[1::2] = -1.0
    out = np.empty((10, 2))
    rpy_settling_velocity(xz, *tab.args, tab.self_zz, out)
    np.testing.assert_allclose(out.ravel(), m @ f, rtol=0, atol=1e-13)
