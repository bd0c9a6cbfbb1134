"""Terminal velocities and the Stokesian-dynamics resistance."""


import numpy as np
import pytest

from sim import SimParams, Simulation, ewald
from sim.hydro import (HydroError, resistance_matrix, terminal_velocities,
                       two_sphere_resistance)
from sim.placement import random_placement

BOX = (6.0, 2.0, 80.0)


def _config_with_near_contacts(seed, n=20, gap=1e-6):
    """Random monolayer with a pair at ``gap`` and a pair at ``gap`` across z = 0."""
    xz = random_placement(n, BOX, seed)
    xz[1] = xz[0] + [2.0 + gap, 0.0] if xz[0, 0] < 3.0 else xz[0] - [2.0 + gap, 0.0]
    xz[2] = [3.0, 0.5]
    xz[3] = [3.0, 80.0 - 1.5 - gap]
    # move anything that now overlaps out of the way, far up the pipe
    keep = [0, 1, 2, 3]
    for i in range(4, n):
        d = xz[i] - xz[keep]
        d[:, 0] -= 6.0 * np.round(d[:, 0] / 6.0)
        d[:, 1] -= 80.0 * np.round(d[:, 1] / 80.0)
        if np.min(np.hypot(*d.T)) < 2.0:
            xz[i] = [1.0 + (i % 2) * 3.0, 20.0 + 2.5 * i]
        keep.append(i)
    pos = np.column_stack([xz[:, 0], np.zeros(n), xz[:, 1]])
    pos[:, 0] %= 6.0
    return pos


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mobility_and_resistance_symmetric_positive_definite(seed):
    pos = _config_with_near_contacts(seed)
    m = ewald.periodic_mobility(pos, BOX)
    assert np.max(np.abs(m - m.T)) < 1e-12 * np.max(np.abs(m))
    assert np.linalg.eigvalsh(m).min() > 0.0
    r = resistance_matrix(pos, BOX)
    assert np.max(np.abs(r - r.T)) < 1e-10 * np.max(np.abs(r))
    ev = np.linalg.eigvalsh(r)
    assert ev.min() > 0.0
    # the near-contact pair makes R stiff: X11A ~ 1/(4 gap) = 2.5e5
    assert ev.max() > 1e5


def test_sd_terminal_velocities_finite_with_touching_self_images():
    # Ly = 2: every sphere touches its own y-images (gap exactly 0)
    pos = _config_with_near_contacts(4)
    v = terminal_velocities(pos, BOX, "sd")
    assert np.all(np.isfinite(v)) and np.all(v[:, 1] == 0.0)
    # fast path (table) against the direct Ewald sum
    v_tab = terminal_velocities(pos, BOX, "sd", method="table")
    v_dir = terminal_velocities(pos, BOX, "sd", method="direct")
    assert np.max(np.abs(v_tab - v_dir)) < 1e-5


def test_none_and_rpy_levels():
    pos = _config_with_near_contacts(5)
    np.testing.assert_array_equal(terminal_velocities(pos, BOX, "none")[:, 2], -1.0)
    m = ewald.periodic_mobility(pos, BOX)
    f = np.zeros(3 * len(pos))
    f[2::3] = -1.0
    np.testing.assert_allclose(terminal_velocities(pos, BOX, "rpy", method="direct"),
                               (m @ f).reshape(-1, 3), atol=1e-12)


@pytest.mark.parametrize("gap", [1e-6, 1e-4, 1e-2, 0.1, 0.5, 1.0, 2.0])
def test_two_spheres_in_large_cell_reproduce_jeffrey_onishi(gap):
    # In a large cubic cell the SD resistance of a pair is the exact
    # two-sphere resistance plus a residue from the periodic images that
    # falls like 1/L: measured here at L = 100 and 200. r_lub = 4.5 so that
    # gap 2 (s = 4, the default cut-off) still gets its correction.
    s = 2.0 + gap
    x11, x12, y11, y12 = two_sphere_resistance(s)
    res = {}
    for L in (100.0, 200.0):
        pos = np.array([[L / 2, L / 2, L / 2], [L / 2, L / 2, L / 2 + s]])
        r = resistance_matrix(pos, (L, L, L), r_lub=4.5)
        got = np.array([r[1, 1], r[1, 3], r[0, 0], r[0, 2]])  # zz: X, xx: Y
        exact = np.array([x11, x12, y11, y12])
        res[L] = got - exact
    # residue ~ 1/L: halves when L doubles (measured ratio 0.488-0.494)
    ratio = np.abs(res[200.0]) / np.abs(res[100.0])
    assert np.all((ratio > 0.45) & (ratio < 0.55)), ratio
    # and is small: measured 0.0054 (gap 1e-6) to 0.0102 (gap 2) at L = 200
    assert np.max(np.abs(res[200.0])) < 3.0 / 200.0
    # relative to the exact functions it vanishes near contact
    if gap <= 1e-4:
        assert np.max(np.abs(res[200.0][:2]) / abs(x11)) < 1e-5


@pytest.mark.parametrize("axis, ref", [(2, 1.5495), (0, 1.3799)])
def test_touching_pair_settles_at_stimson_jeffery_speed(axis, ref):
    # Two touching spheres settling along (1.5495 U0) and across (1.3799 U0)
    # their line of centres: Stimson & Jeffery, Proc. R. Soc. A 111, 110
    # (1926); Batchelor, J. Fluid Mech. 74, 1 (1976). Periodic cells slow
    # them by O(1/L): extrapolate from L = 100 and 200.
    speeds = []
    for L in (100.0, 200.0):
        pos = np.array([[L / 2, L / 2, L / 2], [L / 2, L / 2, L / 2]])
        pos[1, axis] += 2.0 + 1e-8
        v = terminal_velocities(pos, (L, L, L), "sd", gap_min=1e-10)
        assert abs(v[0, 2] - v[1, 2]) < 1e-9
        speeds.append(-v[0, 2])
    v_inf = 2 * speeds[1] - speeds[0]
    assert abs(v_inf - ref) < 2e-3


def test_fixed_wall_spheres_stay_put_and_change_the_flow():
    p = SimParams(wall=True, n=4, hydro="sd", st=10.0)
    pos = np.array([[2.2, 0, 10.0], [3.0, 0, 30.0], [2.4, 0, 50.0], [3.6, 0, 70.0]])
    s = Simulation(p, positions=pos)
    vt = s.terminal_velocities()
    assert np.all(np.isfinite(vt))
    free = Simulation(p.replace(wall=False), positions=pos).terminal_velocities()
    # the fixed column (40 spheres) changes the settling by tens of percent
    assert np.max(np.abs(vt - free)) > 0.05
    allpos = np.vstack([s.positions, s.wall_positions])
    fixed = np.r_[np.zeros(4, bool), np.ones(len(s.wall_positions), bool)]
    v_all = terminal_velocities(allpos, p.box, "sd", fixed=fixed)
    assert np.all(v_all[fixed] == 0.0)
    np.testing.assert_allclose(v_all[~fixed], vt, atol=1e-6)


def test_not_positive_definite_is_a_clear_error():
    from sim.linalg import spd_inverse, spd_solve
    with pytest.raises(HydroError, match="leading minor 2"):
        spd_inverse(np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(HydroError, match="not positive definite"):
        spd_solve(np.diag([1.0, 0.0]), np.ones(2))


def test_bad_arguments():
    with pytest.raises(ValueError, match="shape"):
        terminal_velocities(np.zeros((3, 2)), BOX)
    with pytest.raises(ValueError, match="hydro"):
        terminal_velocities(np.zeros((1, 3)), BOX, hydro="lbm")
    with pytest.raises(ValueError, match="monolayer"):
        terminal_velocities(np.array([[1.0, 0, 1], [4.0, 1.0, 1]]), BOX)
    with pytest.raises(ValueError, match="fixed"):
        terminal_velocities(np.zeros((2, 3)) + [[1, 0, 1], [4, 0, 1]], BOX, fixed=[True])
