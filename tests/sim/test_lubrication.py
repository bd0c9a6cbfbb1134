"""Tests of sim.lubrication: Jeffrey & Onishi (1984) two-sphere resistance,
the inverse RPY pair resistance and the njit fast paths built on them."""

import math

import numpy as np
import pytest
from numba import njit

from sim import lubrication as lub
from sim.lubrication import (
    NEAR_CONTACT_A,
    S_TABLE_MAX,
    XI_JOIN,
    lub_correction,
    near_contact_resistance,
    rpy_inverse_scalars,
    self_image_correction,
    two_sphere_resistance,
)

# Published near-contact constants (Jeffrey & Onishi 1984, eqs.
# 3.17 and 4.15 at lambda = 1): X11A, X12A, Y11A, Y12A.
JO_CONSTANTS = np.array([0.995419, -0.350153, 0.998317, -0.273652])


def design_near_contact(xi):
    """Jeffrey & Onishi's near-contact forms with the published constants."""
    lg = math.log(1.0 / xi)
    sx = 1.0 / (4.0 * xi) + 9.0 / 40.0 * lg + 3.0 / 112.0 * xi * lg
    sy = lg / 6.0
    return np.array([sx, -sx, sy, -sy]) + JO_CONSTANTS


def test_recurrence_reproduces_jo_coefficients():
    # f_k(1) = sum over q of JO's polynomials f_k(lambda), k = 0..6 (JO 1984
    # Table 1, as tabulated in Ichiki's RYUON twobody XA.c / YA.c).
    f_x = [1.0, 3.0, 9.0, 19.0, 93.0, 387.0, 1197.0]
    f_y = [1.0, 1.5, 2.25, 7.375, 29.0625, 70.59375, 230.390625]
    k = np.arange(7)
    np.testing.assert_allclose(lub._xa_coefficients(6) * 4.0 ** k, f_x, rtol=1e-14)
    np.testing.assert_allclose(lub._ya_coefficients(6) * 4.0 ** k, f_y, rtol=1e-14)


@pytest.mark.parametrize("s, expected", [
    # Jeffrey & Onishi (1984), tables of the A functions
    (2.1, (4.032099, -3.381199, 1.393006, -0.659875)),
    (3.0, (1.368480, -0.670175, 1.092102, -0.297176)),
])
def test_design_values(s, expected):
    got = two_sphere_resistance(s)
    assert all(isinstance(v, float) for v in got)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)


def test_series_converged():
    # 40 more terms change nothing at 1e-10 from s = 2.15 on (the remainder
    # falls like y^m m^-2.5, y = 2/s); closer to contact the join takes over.
    b_x, b_y = lub._remainder_coefficients(lub.N_TERMS + 40)
    a, b = lub._near_contact_constants(b_x, b_y)
    s = np.array([2.15, 2.2, 2.5, 3.0, 4.0, 6.0, 8.0, 10.0, 50.0])
    more = np.array(lub._series_resistance(s, b_x, b_y, a, b, XI_JOIN))
    np.testing.assert_allclose(np.array(two_sphere_resistance(s)), more, rtol=0, atol=1e-10)
    # the contact constants converge slowly (log-periodic remainder): 1e-5
    np.testing.assert_allclose(NEAR_CONTACT_A, a, rtol=0, atol=1e-5)


def test_near_contact_forms_at_gap_1e4():
    s = 2.0 + 1e-4
    xi = s - 2.0
    exact = np.array(two_sphere_resistance(s))  # series branch: xi >= XI_JOIN
    # Against the published forms: tolerance 1.5e-4 because (i) the published
    # constants are 100-term truncations of the same sum, off the converged
    # ones by up to 7e-5 (X12A), and (ii) the forms drop the O(xi) term,
    # |B| xi <= 1.3e-5 here.
    np.testing.assert_allclose(exact, design_near_contact(xi), rtol=0, atol=1.5e-4)
    np.testing.assert_allclose(NEAR_CONTACT_A, JO_CONSTANTS, rtol=0, atol=1e-4)
    # Against this module's forms (series constants and O(xi) slope): what is
    # left is O(xi^2 ln xi) ~ 1e-9.
    np.testing.assert_allclose(exact, near_contact_resistance(s), rtol=0, atol=1e-8)


def stimson_jeffery_lambda(s):
    """Drag factor of two equal spheres moving together along their axis.

    Stimson & Jeffery (1926, Proc. R. Soc. A 111, 110), bispherical
    coordinates, cosh(alpha) = s/2:
    lambda = (4/3) sinh(alpha) sum_n n(n+1)/((2n-1)(2n+3)) [1 - (4 sinh^2((n+1/2)alpha)
    - (2n+1)^2 sinh^2(alpha)) / (2 sinh((2n+1)alpha) + (2n+1) sinh(2 alpha))],
    written with e = exp(-(2n+1) alpha) so that no term overflows. It is an
    independent check of X11A + X12A.
    """
    a = math.acosh(s / 2.0)
    n = np.arange(1, int(80.0 / a) + 50, dtype=float)
    k = 2.0 * n + 1.0
    e = np.exp(-k * a)
    sh2 = math.sinh(2.0 * a)
    sh = math.sinh(a)
    one_minus_ratio = e * (2.0 * (1.0 - e) + k * sh2 + k * k * sh * sh) / (
        (1.0 - e * e) + k * sh2 * e)
    terms = n * (n + 1.0) / ((2.0 * n - 1.0) * (2.0 * n + 3.0)) * one_minus_ratio
    return 4.0 / 3.0 * sh * terms[::-1].sum()


def test_together_motion_matches_stimson_jeffery():
    for s in (2.1, 2.5, 3.0, 5.0):
        x11, x12, _, _ = two_sphere_resistance(s)
        assert x11 + x12 == pytest.approx(stimson_jeffery_lambda(s), abs=1e-9)
    # near contact the 200-term series is off by its log-periodic tail
    # (measured 2.4e-6 at s = 2.01, 6e-6 at s = 2.0001)
    for s in (2.01, 2.001, 2.0001):
        x11, x12, _, _ = two_sphere_resistance(s)
        assert x11 + x12 == pytest.approx(stimson_jeffery_lambda(s), abs=2e-5)
    # contact: the published constants give 0.995419 - 0.350153 = 0.645266,
    # 1.2e-4 above the exact limit 0.645141 (Stimson & Jeffery: 0.645142 at
    # s = 2 + 1e-5, slope 0.06)
    exact_contact = stimson_jeffery_lambda(2.00001)
    assert NEAR_CONTACT_A[0] + NEAR_CONTACT_A[1] == pytest.approx(exact_contact, abs=2e-5)
    assert abs((0.995419 - 0.350153) - exact_contact) > 1e-4


def test_far_field_approaches_rpy_inverse():
    # Exact minus RPY inverse: 15/(4 s^4), -45/(4 s^5), 3/(4 s^4), -9/(8 s^5)
    # at leading order (JO's f_4 = 93, f_5 = 387 for X and 29.0625, 70.59375
    # for Y against the expansion of the RPY inverse), with O(s^-2) relative
    # corrections.
    lead = np.array([15.0 / 4.0, -45.0 / 4.0, 3.0 / 4.0, -9.0 / 8.0])
    errs = []
    for s in (40.0, 80.0):
        d = np.array(two_sphere_resistance(s)) - np.array(rpy_inverse_scalars(s))
        scaled = d * np.array([s ** 4, s ** 5, s ** 4, s ** 5])
        errs.append(np.abs(scaled / lead - 1.0))
    assert np.all(errs[0] < 5e-3)
    assert np.all(errs[1] < errs[0] / 3.0)  # ~ s^-2: a factor 4 per doubling


def test_resistance_positive_definite_and_array_form():
    s = np.linspace(2.0001, 20.0, 500)
    x11, x12, y11, y12 = two_sphere_resistance(s)
    assert x11.shape == (500,)
    assert np.all(x11 > np.abs(x12)) and np.all(y11 > np.abs(y12))
    assert np.all(x12 < 0) and np.all(y12 < 0)
    assert two_sphere_resistance(math.inf) == (1.0, 0.0, 1.0, 0.0)


def test_rpy_inverse_values():
    # inverse of [[1, x], [x, 1]], x = 3/(2s) - 1/s^3 (X), 3/(4s) + 1/(2s^3) (Y)
    for s in (2.0, 2.7, 5.0):
        for (i11, i12), x in (((0, 1), 1.5 / s - 1.0 / s ** 3), ((2, 3), 0.75 / s + 0.5 / s ** 3)):
            r = rpy_inverse_scalars(s)
            inv = np.linalg.inv(np.array([[1.0, x], [x, 1.0]]))
            assert r[i11] == pytest.approx(inv[0, 0], rel=1e-13)
            assert r[i12] == pytest.approx(inv[0, 1], rel=1e-13)
    arr = rpy_inverse_scalars(np.array([2.5, 3.5]))
    assert len(arr) == 4 and arr[0].shape == (2,)


def test_fast_path_matches_exact():
    rng = np.random.default_rng(7)
    s = np.concatenate([rng.uniform(2.0, 8.0, 1500),
                        2.0 + np.exp(rng.uniform(math.log(1e-9), math.log(6.0), 1500))])
    s = s[s > 2.0]
    ref = np.array(two_sphere_resistance(s)) - np.array(rpy_inverse_scalars(s))
    fast = np.array([lub_correction(v, 1e-300) for v in s]).T
    err = np.abs(fast - ref).max()
    assert err <= 1e-7, err


def test_joins_are_continuous():
    # the first s with s - 2 >= XI_JOIN and its lower neighbour (near forms)
    s_hi = 2.0 + XI_JOIN
    while s_hi - 2.0 < XI_JOIN:
        s_hi = np.nextafter(s_hi, 3.0)
    s_lo = np.nextafter(s_hi, 0.0)
    assert s_lo - 2.0 < XI_JOIN <= s_hi - 2.0
    # a step in s of 4.4e-16 moves 1/(4 xi) by 1.1e-8; the jump itself ~1e-9
    for f in (two_sphere_resistance, lambda v: lub_correction(v, 1e-300)):
        np.testing.assert_allclose(f(s_lo), f(s_hi), rtol=0, atol=1e-7)
    np.testing.assert_allclose(self_image_correction(s_lo), self_image_correction(s_hi),
                               rtol=0, atol=1e-9)


def test_gap_floor_and_cutoff():
    g = 2.0 ** -10  # 2 + g - 2 == g exactly
    at_floor = lub_correction(2.0 + g, 0.0)
    assert lub_correction(2.0 + 1e-7, g) == at_floor
    assert lub_correction(1.5, g) == at_floor
    assert lub_correction(S_TABLE_MAX, g) == (0.0, 0.0, 0.0, 0.0)
    assert self_image_correction(S_TABLE_MAX + 1.0) == (0.0, 0.0)
    inside = lub_correction(S_TABLE_MAX - 1e-9, g)
    assert 0.0 < inside[0] < 1e-3  # ~ 15/(4 s^4)


def test_self_image_at_contact():
    cx, cy = self_image_correction(2.0)
    assert math.isfinite(cx) and math.isfinite(cy)
    r11x, r12x, r11y, r12y = rpy_inverse_scalars(2.0)
    # exactly this module's near-contact limit (the singular terms cancel)
    assert cx == pytest.approx(NEAR_CONTACT_A[0] + NEAR_CONTACT_A[1] - (r11x + r12x), abs=1e-12)
    assert cy == pytest.approx(NEAR_CONTACT_A[2] + NEAR_CONTACT_A[3] - (r11y + r12y), abs=1e-12)
    # Jeffrey & Onishi's contact limits 0.995419 - 0.350153 and 0.998317 - 0.273652:
    # X within 2e-4 (the published constants are 100-term truncations; the
    # converged X11A + X12A at contact is 0.64514, measured 1.3e-4 below),
    # Y within 2e-5 (measured 4e-6).
    assert cx == pytest.approx(0.995419 - 0.350153 - (r11x + r12x), abs=2e-4)
    assert cy == pytest.approx(0.998317 - 0.273652 - (r11y + r12y), abs=2e-5)


@pytest.mark.parametrize("xi", [1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3])
def test_self_image_continuous_toward_contact(xi):
    s = 2.0 + xi
    x11, x12, y11, y12 = two_sphere_resistance(s)
    r11x, r12x, r11y, r12y = rpy_inverse_scalars(s)
    cx, cy = self_image_correction(s)
    # exact sums lose ~eps / xi to cancellation: 1e-8 at xi = 1e-8
    assert cx == pytest.approx((x11 + x12) - (r11x + r12x), abs=1e-7)
    assert cy == pytest.approx((y11 + y12) - (r11y + r12y), abs=1e-7)
    c0x, c0y = self_image_correction(2.0)
    # slopes at contact are -0.012 (X) and -0.050 (Y)
    assert abs(cx - c0x) <= 0.1 * xi and abs(cy - c0y) <= 0.1 * xi


@njit
def _sum_corrections(s_values, gap_min):
    acc = 0.0
    for s in s_values:
        a, b, c, d = lub_correction(s, gap_min)
        e, f = self_image_correction(s)
        acc += a + b + c + d + e + f
    return acc


def test_fast_paths_callable_from_njit():
    s = np.array([2.0, 2.05, 3.0, 7.5])
    expected = sum(sum(lub_correction(v, 1e-4)) + sum(self_image_correction(v)) for v in s)
    assert _sum_corrections(s, 1e-4) == pytest.approx(expected, rel=1e-14)


@pytest.mark.parametrize("bad", [2.0, 1.5, -3.0, math.nan, -math.inf])
def test_resistance_rejects_contact_overlap_nan(bad):
    with pytest.raises(ValueError, match="s"):
        two_sphere_resistance(bad)


def test_bad_input_errors():
    with pytest.raises(ValueError, match=r"s .*> 2"):
        two_sphere_resistance(np.array([3.0, 2.0, 4.0]))
    with pytest.raises(ValueError, match="1-D"):
        two_sphere_resistance(np.full((2, 2), 3.0))
    with pytest.raises(ValueError, match="s"):
        rpy_inverse_scalars(1.99)
    with pytest.raises(ValueError, match="gap"):
        lub_correction(1.9, 0.0)
    with pytest.raises(ValueError, match="gap"):
        lub_correction(math.nan, 1e-3)
    with pytest.raises(ValueError, match="s must be >= 2"):
        self_image_correction(1.99)
