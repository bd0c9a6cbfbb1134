"""Tests of the periodic RPY mobility (Beenakker 1986 Ewald sum), sim/ewald.py."""

import math

import numpy as np
import pytest

from granviz.bench.ewald_numpy import periodic_mobility_numpy
from sim.ewald import (
    ewald_parameters,
    periodic_mobility,
    periodic_pair_remainder,
    periodic_pair_tensors,
    periodic_self_tensor,
    rpy_far,
    rpy_overlap_correction,
)

BOX = np.array([6.0, 2.0, 80.0])

# One sphere in a cubic cell of side L, RPY Ewald, exact for L >= 2
# (Hasimoto 1959; Beenakker 1986; Hasimoto's constant 2.8372974794806).
HASIMOTO = 2.8372974794806


def single_sphere_exact(L):
    return 1.0 - HASIMOTO / L + (4.0 * math.pi / 3.0) / L ** 3


def min_image(d, box):
    return d - box * np.rint(d / box)


@pytest.fixture
def make_config():
    """Factory: N spheres in the 6 x 2 x 80 cell with the hard cases built in.

    Pairs: gap 1e-6 in x; overlapping at r = 1.5; touching across the x
    boundary (gap 1e-6); overlapping at r = 0.8 (series branch of the kernel).
    Ly = 2, so every sphere also touches its own y-images. The rest are
    random and non-overlapping. ``mono``: every centre at y = 0.
    """

    def make(n, mono, seed):
        rng = np.random.default_rng(seed)
        pos = [[1.0, 0.0, 10.0], [3.0 + 1e-6, 0.0, 10.0],
               [2.0, 0.0, 30.0], [2.0 + 0.9, 0.0, 31.2],
               [0.5, 0.0, 50.0], [4.5 - 1e-6, 0.0, 50.0],
               [4.0, 0.0, 70.0], [4.0, 0.0, 70.8]]
        pos = [np.array(p) for p in pos]
        if not mono:
            for k in range(0, 8, 2):
                pos[k][1] = pos[k + 1][1] = 2.0 * rng.random()
        while len(pos) < n:
            p = rng.random(3) * BOX
            if mono:
                p[1] = 0.0
            if all(np.linalg.norm(min_image(p - q, BOX)) >= 2.0 for q in pos):
                pos.append(p)
        return np.array(pos)

    return make


# ---------------------------------------------------------------- free RPY


def test_rpy_far_values():
    # r = 3 along x: xx = 3/(2r) - 1/r^3, yy = zz = 3/(4r) + 1/(2r^3) (Rotne-Prager far form)
    m = rpy_far(np.array([3.0, 0.0, 0.0]))
    assert m[0, 0] == pytest.approx(0.5 - 1.0 / 27.0, abs=1e-15)
    assert m[1, 1] == pytest.approx(0.25 + 1.0 / 54.0, abs=1e-15)
    assert m[2, 2] == pytest.approx(0.25 + 1.0 / 54.0, abs=1e-15)
    assert np.abs(m - np.diag(np.diag(m))).max() < 1e-16


def test_overlap_correction_zero_beyond_contact_and_continuous():
    e = np.array([0.48, 0.6, 0.64])  # unit vector
    assert np.all(rpy_overlap_correction(2.0 * e) == 0.0)
    assert np.all(rpy_overlap_correction(2.7 * e) == 0.0)
    # both forms agree at r = 2: 14/32 I + 6/32 rr
    assert np.abs(rpy_overlap_correction((2.0 - 1e-9) * e)).max() < 1e-8
    # far + correction = overlap form (1 - 9r/32) I + (3r/32) rr, here r = 1
    m = rpy_far(e) + rpy_overlap_correction(e)
    expect = (1.0 - 9.0 / 32.0) * np.eye(3) + (3.0 / 32.0) * np.outer(e, e)
    assert np.abs(m - expect).max() < 1e-14


# ------------------------------------------------------------ single sphere


@pytest.mark.parametrize("L", [2.5, 3.0, 5.0, 10.0])
def test_single_sphere_cubic_cell_exact_for_every_xi(L):
    box = (L, L, L)
    xi0, _, _ = ewald_parameters(box)
    exact = single_sphere_exact(L)
    for f in (0.5, 1.0, 2.0, 4.0):
        s = periodic_self_tensor(box, xi=f * xi0)
        assert np.abs(np.diag(s) - exact).max() < 1e-8, (L, f)
        assert np.abs(s - np.diag(np.diag(s))).max() < 1e-12


def test_single_sphere_reference_numbers():
    # Hasimoto (1959) with the RPY self term: L = 3: 0.2093745515; L = 10: 0.7204590423
    assert single_sphere_exact(3.0) == pytest.approx(0.2093745515, abs=1e-10)
    assert single_sphere_exact(10.0) == pytest.approx(0.7204590423, abs=1e-10)
    assert periodic_self_tensor((3.0, 3.0, 3.0))[2, 2] == pytest.approx(0.2093745515, abs=1e-9)
    assert periodic_self_tensor((10.0, 10.0, 10.0))[0, 0] == pytest.approx(0.7204590423, abs=1e-9)


def test_self_tensor_default_cell_diagonal_anisotropic():
    s = periodic_self_tensor(BOX)
    assert np.abs(s - np.diag(np.diag(s))).max() < 1e-12
    # The cell is a sheet of spheres repeated every Lz: in-plane forces drive a
    # zero-mean Couette-like flow u(0) = F Lz / (12 mu Lx Ly), i.e.
    # 6 pi Lz / (12 Lx Ly) = 10.47 in these units, up to O(1) near-field terms;
    # forces across the sheet cannot drive such a flow (incompressibility).
    sheet = 6.0 * math.pi * BOX[2] / (12.0 * BOX[0] * BOX[1])
    assert abs(s[0, 0] - sheet) < 0.5
    assert abs(s[1, 1] - sheet) < 0.5
    assert 0.0 < s[2, 2] < 1.0
    assert abs(s[0, 0] - s[1, 1]) > 0.1
    one = periodic_mobility(np.array([[1.0, 0.0, 5.0]]), BOX)
    assert np.abs(one - s).max() < 1e-15
    assert np.abs(periodic_mobility_numpy(np.array([[1.0, 0.0, 5.0]]), BOX) - s).max() < 1e-12


# ------------------------------------------------------------------- pairs


def test_pair_tensors_independent_of_xi():
    rng = np.random.default_rng(7)
    d = (rng.random((40, 3)) - 0.5) * BOX
    d = np.vstack([d, [[0.5, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 2.0],
                       [3.0, 1.0, 40.0], [-17.0, 5.0, 100.0]]])
    ref = periodic_pair_tensors(d, BOX)
    assert ref.shape == (d.shape[0], 3, 3)
    for xi in (0.12, 0.2, 0.5, 1.0):
        m = periodic_pair_tensors(d, BOX, xi=xi)
        assert np.abs(m - ref).max() < 1e-9, xi
    assert np.abs(ref - ref.transpose(0, 2, 1)).max() == 0.0
    # even in d and periodic
    assert np.abs(periodic_pair_tensors(-d, BOX) - ref).max() < 1e-12
    assert np.abs(periodic_pair_tensors(d + 3 * BOX, BOX) - ref).max() < 1e-12


def test_pair_remainder_smooth_and_consistent():
    rng = np.random.default_rng(8)
    d = (rng.random((20, 3)) - 0.5) * BOX
    far = np.array([rpy_far(min_image(q, BOX)) for q in d])
    rem = periodic_pair_remainder(d, BOX)
    assert np.abs(rem + far - periodic_pair_tensors(d, BOX)).max() < 1e-12
    # at d = 0 the remainder is the images' share of the self mobility
    self_images = periodic_self_tensor(BOX) - np.eye(3)
    r0 = periodic_pair_remainder(np.zeros((1, 3)), BOX)[0]
    assert np.abs(r0 - self_images).max() < 1e-12
    # smooth through d = 0 (series branch) and independent of xi
    small = np.array([[1e-6, 0.0, 0.0], [0.0, 0.0, 1e-3], [0.3, 0.0, 0.4]])
    rs = periodic_pair_remainder(small, BOX)
    assert np.abs(rs[0] - r0).max() < 1e-9
    assert np.abs(rs[1] - r0).max() < 1e-5
    for xi in (0.15, 1.0, 3.0):
        assert np.abs(periodic_pair_remainder(small, BOX, xi=xi) - rs).max() < 1e-9


def test_large_cubic_cell_approaches_free_rpy():
    # L -> inf, |d| << L: M_pair(d) = far(d) + (M_self - 1) + O(|d|^2 / L^3);
    # the image correction M_self - 1 = -2.8373/L + O(1/L^3) is isotropic.
    L = 200.0
    box = (L, L, L)
    s = periodic_self_tensor(box)
    assert s[0, 0] - 1.0 == pytest.approx(single_sphere_exact(L) - 1.0, abs=1e-9)
    corr = s - np.eye(3)
    assert abs(corr[0, 0] + HASIMOTO / L) < 1e-6
    d = np.array([[4.0, 0.0, 0.0], [2.5, 1.5, -3.0]])
    m = periodic_pair_tensors(d, box)
    for q in range(2):
        err = np.abs(m[q] - rpy_far(d[q]) - corr).max()
        assert err < 3e-5  # against a correction of 1.4e-2
        assert np.abs(m[q] - rpy_far(d[q])).max() > 1e-2


def test_pair_tensors_are_the_off_diagonal_blocks(make_config):
    pos = make_config(10, True, 1)
    mob = periodic_mobility(pos, BOX)
    for i, j in [(0, 1), (2, 3), (4, 5), (6, 7), (0, 9), (3, 8)]:
        d = min_image(pos[i] - pos[j], BOX)
        block = periodic_pair_tensors(d[None], BOX)[0]
        for n in np.ndindex(3, 3, 3):
            block += rpy_overlap_correction(d + (np.array(n) - 1) * BOX)
        assert np.abs(mob[3 * i:3 * i + 3, 3 * j:3 * j + 3] - block).max() < 1e-12


# ------------------------------------------------------------ full matrix


@pytest.mark.parametrize("mono", [True, False], ids=["monolayer", "3d"])
def test_mobility_symmetric_positive_definite(make_config, mono):
    pos = make_config(16, mono, 3)
    m = periodic_mobility(pos, BOX)
    assert m.shape == (48, 48)
    assert np.abs(m - m.T).max() <= 1e-14
    assert np.linalg.eigvalsh(m).min() > 0.0


def test_mobility_positive_definite_many_overlaps():
    # a dense tangle of overlapping spheres (r < 2 everywhere) stays positive
    # definite: the overlap form makes every image pair a positive Fourier sum
    rng = np.random.default_rng(11)
    pos = np.array([3.0, 0.0, 40.0]) + rng.normal(scale=1.0, size=(12, 3))
    ev = np.linalg.eigvalsh(periodic_mobility(pos, BOX))
    assert ev.min() > 0.0


def test_coincident_spheres_move_together():
    # overlap form at r = 0 is I: the pair block equals the self block
    p = np.array([[2.0, 0.0, 7.0], [2.0, 0.0, 7.0]])
    m = periodic_mobility(p, BOX)
    assert np.abs(m[:3, 3:] - m[:3, :3]).max() < 1e-12
    # and it is continuous: r = 1e-4 differs from r = 0 by O(r)
    q = p.copy()
    q[1, 0] += 1e-4
    assert np.abs(periodic_mobility(q, BOX) - m).max() < 1e-4


@pytest.mark.parametrize("mono", [True, False], ids=["monolayer", "3d"])
def test_translation_invariance(make_config, mono):
    pos = make_config(12, mono, 5)
    m = periodic_mobility(pos, BOX)
    shift = np.array([3.7, 0.9, 55.1]) if not mono else np.array([3.7, 0.0, 55.1])
    assert np.abs(periodic_mobility(pos + shift, BOX) - m).max() < 1e-12
    assert np.abs(periodic_mobility(pos - 7.0 * BOX, BOX) - m).max() < 1e-12


@pytest.mark.parametrize("mono", [True, False], ids=["monolayer", "3d"])
def test_numba_matches_numpy(make_config, mono):
    pos = make_config(12, mono, 9)
    fast = periodic_mobility(pos, BOX)
    plain = periodic_mobility_numpy(pos, BOX)
    assert np.abs(fast - plain).max() < 1e-12
    cube = (5.0, 5.0, 5.0)
    pos = np.random.default_rng(2).random((6, 3)) * 5.0
    assert np.abs(periodic_mobility(pos, cube, xi=0.9)
                  - periodic_mobility_numpy(pos, cube, xi=0.9)).max() < 1e-12


def test_convergence_with_tol(make_config):
    pos = make_config(10, False, 4)
    ref = periodic_mobility(pos, BOX, tol=1e-13)
    d6 = np.abs(periodic_mobility(pos, BOX, tol=1e-6) - ref).max()
    d12 = np.abs(periodic_mobility(pos, BOX, tol=1e-12) - ref).max()
    d10 = np.abs(periodic_mobility(pos, BOX, tol=1e-10) - ref).max()
    assert d6 <= 1e-6
    assert d10 <= 1e-10
    assert d12 <= 1e-11
    assert d6 > d10  # the tolerance does something
    _, r6, k6 = ewald_parameters(BOX, tol=1e-6, xi=0.3)
    _, r12, k12 = ewald_parameters(BOX, tol=1e-12, xi=0.3)
    assert r12 > r6 and k12 > k6


def test_ewald_parameters_choice():
    xi, r_cut, k_cut = ewald_parameters(BOX)
    assert xi > 0 and r_cut > 0 and k_cut > 0
    xg, rg, kg = ewald_parameters(BOX, xi=0.5)
    assert xg == 0.5
    # larger xi moves work from real to reciprocal space
    assert rg < r_cut and kg > k_cut
    # a larger cubic cell wants a smaller splitting parameter
    assert ewald_parameters((20.0, 20.0, 20.0))[0] < ewald_parameters((5.0, 5.0, 5.0))[0]


# -------------------------------------------------------------- bad input


@pytest.mark.parametrize("box", [(6.0, 2.0), (6.0, 1.5, 80.0), (6.0, np.nan, 80.0),
                                 (6.0, 2.0, np.inf), "abc"])
def test_bad_box(box):
    with pytest.raises(ValueError, match="box"):
        ewald_parameters(box)
    with pytest.raises(ValueError, match="box"):
        periodic_mobility(np.zeros((2, 3)), box)


@pytest.mark.parametrize("tol", [0.0, 1.0, -1e-3, np.nan, "x"])
def test_bad_tol(tol):
    with pytest.raises(ValueError, match="tol"):
        ewald_parameters(BOX, tol=tol)
    with pytest.raises(ValueError, match="tol"):
        periodic_self_tensor(BOX, tol=tol)


@pytest.mark.parametrize("xi", [0.0, -0.3, np.nan, np.inf])
def test_bad_xi(xi):
    with pytest.raises(ValueError, match="xi"):
        ewald_parameters(BOX, xi=xi)


def test_bad_positions_and_separations():
    with pytest.raises(ValueError, match="positions"):
        periodic_mobility(np.zeros(3), BOX)
    with pytest.raises(ValueError, match="positions"):
        periodic_mobility(np.zeros((4, 2)), BOX)
    with pytest.raises(ValueError, match="positions"):
        periodic_mobility_numpy(np.array([[0.0, np.nan, 0.0]]), BOX)
    with pytest.raises(ValueError, match="d"):
        periodic_pair_tensors(np.zeros((5, 4)), BOX)
    with pytest.raises(ValueError, match="lattice"):
        periodic_pair_tensors(np.array([[1.0, 0.0, 0.0], [6.0, -2.0, 80.0]]), BOX)
