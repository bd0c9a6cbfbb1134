"""Two-sphere lubrication functions for Stokesian dynamics (equal spheres).

Units: lengths in the sphere radius a, s = r/a the centre distance, resistance
in 6 pi mu a (the isolated sphere has X11A = Y11A = 1). Only the translational
A functions enter the force-only Stokesian dynamics (Brady & Bossis 1988,
rotation neglected; :mod:`sim.resistance`).

Three layers:

1. :func:`two_sphere_resistance` - the exact X11A, X12A, Y11A, Y12A of
   Jeffrey & Onishi (1984, J. Fluid Mech. 139, 261), from their twin-multipole
   recurrences (P, V for X; P, V, Q for Y; eqs. 3.6-3.9 and 4.6-4.8) at size
   ratio lambda = 1, summed in their "resummed" form (eqs. 3.17, 4.15-4.16)
   in which the near-contact singular parts are subtracted term by term.
   Below the gap ``XI_JOIN`` the near-contact forms take over.
2. :func:`rpy_inverse_scalars` - the inverse of the two-sphere
   Rotne-Prager-Yamakawa mobility, the far-field part that Stokesian dynamics
   already holds in M^-1 and subtracts (Brady & Bossis 1988).
3. :func:`lub_correction` and :func:`self_image_correction` - njit fast paths
   for the simulation's pair loop, interpolating a table of the smooth
   remainder after the analytic singular terms are removed.

Notes on the series (measured with this module; see the tests):

- With lambda = 1 the coefficients of (2/s)^m, c_m = 4^-m f_m(1), tend to
  g1 = 1/4 (X) and 0 (Y); after the singular Taylor parts are removed the
  remainder b_m falls off as m^-3 in the "apart" motion and as a slowly
  decaying (m^-2.5 to m^-3), log-periodic wave in the "together" motion (its
  (-1)^m part). Hence the series converges fast for s >= 2.2 (200 against
  240 terms: 2e-14) but slowly at contact: the contact constants of 200
  terms are good to ~1e-5.
- The published near-contact constants (0.995419, 0.350153, 0.998317,
  0.273652; Jeffrey & Onishi 1984) are the 100-term truncations of exactly this sum
  (summed to M = 100 as in Townsend's 2018 scripts they come out to all six
  digits). With 200 to 300 terms the sums settle at 0.995356-0.995361 and
  0.350218-0.350221 for X, 0.998321-0.998325 and 0.273660-0.273664 for Y.
  X11A + X12A (the two spheres moving together along their axis) equals
  Stimson & Jeffery's (1926) exact bispherical series to 1e-15 at s >= 2.5,
  1e-9 at s = 2.1 and 6e-6 at s = 2.0001; its contact limit is 0.645141
  (this series: 0.645135; the published constants: 0.645266).
- The near-contact forms used here are the JO forms with the constants
  (A) of this series and the next, O(xi), term (B) from the same series, so
  the join at ``XI_JOIN`` is continuous to ~1e-9.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "N_TERMS", "XI_JOIN", "S_TABLE_MAX", "NEAR_CONTACT_A", "NEAR_CONTACT_B",
    "two_sphere_resistance", "near_contact_resistance", "rpy_inverse_scalars",
    "lub_correction", "self_image_correction",
]

#: Number of terms m = 0..N_TERMS of the 1/s series (JO's f_m).
N_TERMS = 200
#: Gap xi = s - 2 below which the near-contact forms replace the series.
XI_JOIN = 1.0e-4
#: The fast path returns zeros from this centre distance on (r_lub <= this).
S_TABLE_MAX = 10.0
#: Table step in u = ln(xi).
_TABLE_STEP = 0.02

# JO's near-contact coefficients g1, g2, g3 at lambda = 1: X, and Y (whose
# g3 = (2/375)(16 - 45 + 58 - 45 + 16)/8 vanishes at lambda = 1).
G1_X = 0.25
G2_X = 9.0 / 40.0
G3_X = 3.0 / 112.0
G2_Y = 1.0 / 6.0


# ---------------------------------------------------------------------------
# Jeffrey & Onishi twin-multipole recurrences
# ---------------------------------------------------------------------------

@njit(cache=True)
def _binomial_table(m):
    """Pascal's triangle C[i, j] = binom(i, j) for 0 <= j <= i <= m (float64)."""
    c = np.zeros((m + 1, m + 1))
    for i in range(m + 1):
        c[i, 0] = 1.0
        for j in range(1, i + 1):
            c[i, j] = c[i - 1, j - 1] + c[i - 1, j]
    return c


@njit(cache=True)
def _packed_layout(k_max):
    """Packed storage of P_{n p q} (and V, Q) for n + p + q <= k_max + 1.

    The recurrences make P, V, Q vanish unless n <= p + 1. An entry is stored
    at off[q, p + n] + n - 1: for fixed (q, d = p + n) the n = 1..(d + 1)//2
    entries are contiguous, so every sum over s in the recurrences, which
    reads X_{s (d - s) q'} for fixed d and q', is a contiguous dot product.
    """
    t = k_max + 1
    off = np.zeros((t + 1, t + 2), dtype=np.int64)
    total = 0
    for q in range(t + 1):
        for d in range(1, t + 1 - q):
            off[q, d] = total
            total += (d + 1) // 2
    return off, total


@njit(cache=True)
def _factor_tables(k_max, y_kind):
    """n,s factors of the recurrences with the binomials folded in, (k+2, k+2)."""
    nn = k_max + 2
    cb = _binomial_table(nn)
    fa = np.zeros((nn, nn))
    fg = np.zeros((nn, nn))
    fb = np.zeros((nn, nn))
    fqq = np.zeros((nn, nn))
    fqp = np.zeros((nn, nn))
    for n in range(1, nn):
        for s in range(1, nn - n):
            if y_kind:
                b = cb[n + s, n + 1]
                fa[n, s] = b * (2 * n + 1) / (2.0 * (n + 1)) * (
                    3.0 * (n + s) - (n * s + 1.0) * (2 * n * s - s - n + 2)) / (
                    s * (n + s) * (2.0 * s - 1))
                fqq[n, s] = b * s / (n + 1.0)
                fqp[n, s] = -b * 3.0 / (2.0 * n * s * (n + 1))
            else:
                b = cb[n + s, n]
                fa[n, s] = b * n * (2 * n + 1) * (2 * n * s - n - s + 2) / (
                    2.0 * (n + 1) * (2 * s - 1) * (n + s))
            fg[n, s] = b * n * (4 * n * n - 1) / (2.0 * (n + 1) * (2 * s + 1))
            fb[n, s] = b
    return fa, fg, fb, fqq, fqp


@njit(cache=True, inline="always")
def _dot(f, arr, base, count):
    """sum_{s=1}^{count} f[s] arr[base + s - 1]."""
    acc = 0.0
    for j in range(count):
        acc += f[j + 1] * arr[base + j]
    return acc


@njit(cache=True)
def _twin_multipole_coefficients(k_max, y_kind):
    """Coefficients c_m of (2/s)^m of the X^A (y_kind False) or Y^A functions.

    Jeffrey & Onishi (1984), lambda = 1. X^A, eqs. (3.6)-(3.9):

        P_npq = sum_{s=1}^{q} C(n+s, n) [ n(2n+1)(2ns-n-s+2) / (2(n+1)(2s-1)(n+s))
                    P_{s(q-s)(p-n+1)} - n(2n-1)/(2(n+1)) P_{s(q-s)(p-n-1)}
                    - n(4n^2-1)/(2(n+1)(2s+1)) V_{s(q-s-2)(p-n+1)} ],
        V_npq = P_npq - 2n/((n+1)(2n+3)) sum_{s=1}^{q} C(n+s, n) P_{s(q-s)(p-n-1)};

    Y^A, eqs. (4.6)-(4.8):

        P_npq = sum_s C(n+s, n+1) [ (2n+1)/(2(n+1)) (3(n+s) - (ns+1)(2ns-s-n+2))
                    / (s(n+s)(2s-1)) P_{s(q-s)(p-n+1)} + n(2n-1)/(2(n+1)) P_{s(q-s)(p-n-1)}
                    + n(4n^2-1)/(2(n+1)(2s+1)) V_{s(q-s-2)(p-n+1)}
                    - 2(4n^2-1)/(3(n+1)) Q_{s(q-s-1)(p-n+1)} ],
        V_npq = P_npq + 2n/((n+1)(2n+3)) sum_s C(n+s, n+1) P_{s(q-s)(p-n-1)},
        Q_npq = sum_s C(n+s, n+1) [ s/(n+1) Q_{s(q-s-1)(p-n)}
                    - 3/(2ns(n+1)) P_{s(q-s)(p-n)} ];

    P_100 = V_100 = 1, Q_100 = 0, f_k(lambda) = 2^k sum_q P_{1(k-q)q} lambda^q.
    Returns c_m = f_m(1) / 4^m, m = 0..k_max: X11A = sum_even c_m (2/s)^m,
    X12A = -sum_odd c_m (2/s)^m (the same for Y).
    """
    off, total = _packed_layout(k_max)
    p_arr = np.zeros(total)
    v_arr = np.zeros(total)
    q_arr = np.zeros(total)
    fa, fg, fb, fqq, fqp = _factor_tables(k_max, y_kind)
    p_arr[off[0, 1]] = 1.0
    v_arr[off[0, 1]] = 1.0
    sgn = 1.0 if y_kind else -1.0
    for t in range(2, k_max + 2):
        for n in range(1, t + 1):
            beta = n * (2 * n - 1) / (2.0 * (n + 1))
            delta = 2.0 * n / ((n + 1) * (2 * n + 3))
            eps = 2.0 * (4 * n * n - 1) / (3.0 * (n + 1))
            for p in range(n - 1, t - n + 1):
                q = t - n - p
                if q <= 0:
                    continue
                q1 = p - n + 1
                q2 = p - n - 1
                q3 = p - n
                # X_{s (q - s) q'} with s = 1..(q + 1)//2 sit at off[q', q] + s - 1
                acc = _dot(fa[n], p_arr, off[q1, q], (q + 1) // 2)
                if q >= 3:
                    acc += sgn * _dot(fg[n], v_arr, off[q1, q - 2], (q - 1) // 2)
                if y_kind and q >= 2:
                    acc -= eps * _dot(fb[n], q_arr, off[q1, q - 1], q // 2)
                acc2 = 0.0
                if q2 >= 0:
                    acc2 = _dot(fb[n], p_arr, off[q2, q], (q + 1) // 2)
                i = off[q, p + n] + n - 1
                p_arr[i] = acc + sgn * beta * acc2
                v_arr[i] = p_arr[i] + sgn * delta * acc2
                if y_kind and q3 >= 0:
                    accq = _dot(fqp[n], p_arr, off[q3, q], (q + 1) // 2)
                    if q >= 2:
                        accq += _dot(fqq[n], q_arr, off[q3, q - 1], q // 2)
                    q_arr[i] = accq
    c = np.zeros(k_max + 1)
    for k in range(k_max + 1):
        sm = 0.0
        for q in range(k + 1):
            sm += p_arr[off[q, k - q + 1]]
        c[k] = sm * 0.5 ** k
    return c


def _xa_coefficients(k_max):
    """c_m of the X^A series (see :func:`_twin_multipole_coefficients`)."""
    return _twin_multipole_coefficients(k_max, False)


def _ya_coefficients(k_max):
    """c_m of the Y^A series (see :func:`_twin_multipole_coefficients`)."""
    return _twin_multipole_coefficients(k_max, True)


def _remainder_coefficients(k_max):
    """Series coefficients minus the Taylor coefficients of the singular parts.

    In y = 2/s the singular parts of JO's resummed forms (3.17, 4.15-4.16)
    at lambda = 1 are

        X, even: g1/(1-y^2) - g2 ln(1-y^2) - g3 (1-y^2) ln(1-y^2),
        X, odd:  g1 y/(1-y^2) + g2 ln((1+y)/(1-y)) + g3 (1-y^2) ln((1+y)/(1-y)) + 2 g3 y,
        Y, even: -g2 ln(1-y^2),   Y, odd: g2 ln((1+y)/(1-y)),

    whose y^m coefficients are g1 + 2 g2/m - 4 g3/(m (m-2)) (m = 2: g1 + g2 + g3;
    m = 0: g1) for X and 2 g2/m for Y. Returns (b_x, b_y), shape (k_max + 1,).
    """
    m = np.arange(k_max + 1, dtype=float)
    a_x = np.empty(k_max + 1)
    a_x[0] = G1_X
    mm = m[1:]
    m1 = np.where(mm == 2.0, -2.0, mm - 2.0)
    a_x[1:] = G1_X + 2.0 * G2_X / mm - 4.0 * G3_X / (mm * m1)
    a_y = np.zeros(k_max + 1)
    a_y[1:] = 2.0 * G2_Y / mm
    return _xa_coefficients(k_max) - a_x, _ya_coefficients(k_max) - a_y


def _near_contact_constants(b_x, b_y):
    """Constants A and O(xi) slopes B of the near-contact forms from the series.

    Expanding the singular parts and sum_m b_m y^m, y = 2/(2 + xi), about
    xi = 0 gives X11A = g1/xi + g2 ln(1/xi) + A + g3 xi ln(1/xi) + B xi + ...
    with A = 3 g1/4 + sum_even b_m, B = g1/16 + 3 g2/4 - (1/2) sum_even m b_m, and
    similarly for the other three functions (JO 1984, eqs. 3.17, 4.15-4.16).
    Returns A, B: (4,) arrays in the order (X11A, X12A, Y11A, Y12A).
    """
    m = np.arange(b_x.size, dtype=float)
    ev = (np.arange(b_x.size) % 2) == 0
    od = ~ev
    ln2 = math.log(2.0)
    a = np.array([
        0.75 * G1_X + b_x[ev].sum(),
        -(0.25 * G1_X + 2.0 * G2_X * ln2 + 2.0 * G3_X + b_x[od].sum()),
        b_y[ev].sum(),
        -(2.0 * G2_Y * ln2 + b_y[od].sum()),
    ])
    b = np.array([
        G1_X / 16.0 + 0.75 * G2_X - 0.5 * (m * b_x)[ev].sum(),
        -(-G1_X / 16.0 + 0.25 * G2_X + 2.0 * G3_X * ln2 - G3_X - 0.5 * (m * b_x)[od].sum()),
        0.75 * G2_Y - 0.5 * (m * b_y)[ev].sum(),
        -(0.25 * G2_Y - 0.5 * (m * b_y)[od].sum()),
    ])
    return a, b


# ---------------------------------------------------------------------------
# Evaluation kernels
# ---------------------------------------------------------------------------

@njit(cache=True, inline="always")
def _rpy_inverse(s):
    """Inverse two-sphere RPY mobility (Rotne & Prager 1969), s >= 2, units 6 pi mu a."""
    s2 = s * s
    s3 = s2 * s
    s6 = s3 * s3
    u = 3.0 * s2 - 2.0
    dx = 4.0 * s6 - u * u
    dy = 16.0 * s6 - 9.0 * s2 * s2 - 12.0 * s2 - 4.0
    return (4.0 * s6 / dx, -2.0 * s3 * u / dx,
            16.0 * s6 / dy, -4.0 * s3 * (3.0 * s2 + 2.0) / dy)


@njit(cache=True)
def _series_kernel(s_arr, b_x, b_y, a, b, xi_join):
    """Exact X11A, X12A, Y11A, Y12A at each s > 2: (4, n) array.

    JO resummed series (module docstring) for xi = s - 2 >= xi_join, the
    near-contact forms g1/xi + g2 ln(1/xi) + A + g3 xi ln(1/xi) + B xi (and
    their Y, 12 analogues) below.
    """
    n = s_arr.shape[0]
    out = np.empty((4, n))
    k = b_x.shape[0] - 1
    for i in range(n):
        s = s_arr[i]
        xi = s - 2.0
        if xi < xi_join:
            lg = -math.log(xi)
            sx = G1_X / xi + G2_X * lg + G3_X * xi * lg
            sy = G2_Y * lg
            out[0, i] = sx + a[0] + b[0] * xi
            out[1, i] = -sx + a[1] + b[1] * xi
            out[2, i] = sy + a[2] + b[2] * xi
            out[3, i] = -sy + a[3] + b[3] * xi
            continue
        if math.isinf(s):
            out[0, i] = 1.0
            out[1, i] = 0.0
            out[2, i] = 1.0
            out[3, i] = 0.0
            continue
        y = 2.0 / s
        y2 = y * y
        ex = 0.0
        ey = 0.0
        ox = 0.0
        oy = 0.0
        top = k if k % 2 == 0 else k - 1
        for mm in range(top, -1, -2):
            ex = ex * y2 + b_x[mm]
            ey = ey * y2 + b_y[mm]
        top = k if k % 2 == 1 else k - 1
        for mm in range(top, 0, -2):
            ox = ox * y2 + b_x[mm]
            oy = oy * y2 + b_y[mm]
        ox *= y
        oy *= y
        # 1 - y^2 without cancellation near contact
        omy2 = (xi / s) * (1.0 + y)
        l1 = math.log(omy2)
        l2 = math.log1p(4.0 / xi)
        out[0, i] = G1_X / omy2 - G2_X * l1 - G3_X * omy2 * l1 + ex
        out[1, i] = -(G1_X * y / omy2 + G2_X * l2 + G3_X * omy2 * l2 + 2.0 * G3_X * y + ox)
        out[2, i] = -G2_Y * l1 + ey
        out[3, i] = -(G2_Y * l2 + oy)
    return out


def _as_distance_array(s, name, strict):
    """Validate s: (array, was_scalar). strict: s > 2 required, else s >= 2."""
    arr = np.asarray(s, dtype=float)
    if arr.ndim > 1:
        raise ValueError(f"{name} must be a float or a 1-D array, got shape {arr.shape}")
    flat = np.atleast_1d(arr)
    bad = ~(flat > 2.0) if strict else ~(flat >= 2.0)
    if bad.any():
        first = flat[bad][0]
        need = "> 2 (s = 2 is contact, where the terms are singular)" if strict else ">= 2"
        raise ValueError(f"{name} (centre distance in sphere radii) must be {need}; got {first!r}")
    return np.ascontiguousarray(flat), arr.ndim == 0


def _series_resistance(s, b_x, b_y, a, b, xi_join):
    """Evaluate the four functions with given coefficients (tests use this)."""
    arr, scalar = _as_distance_array(s, "s", strict=True)
    out = _series_kernel(arr, b_x, b_y, a, b, xi_join)
    if scalar:
        return tuple(float(v) for v in out[:, 0])
    return out[0], out[1], out[2], out[3]


# ---------------------------------------------------------------------------
# Module tables (built once at import, ~0.3 s)
# ---------------------------------------------------------------------------

_B_X, _B_Y = _remainder_coefficients(N_TERMS)
NEAR_CONTACT_A, NEAR_CONTACT_B = _near_contact_constants(_B_X, _B_Y)
NEAR_CONTACT_A.setflags(write=False)
NEAR_CONTACT_B.setflags(write=False)


def two_sphere_resistance(s):
    """Exact translational resistance functions of two equal spheres.

    Jeffrey & Onishi (1984, J. Fluid Mech. 139, 261), lambda = 1: the
    twin-multipole series (eqs. 3.6-3.9, 4.6-4.8) with ``N_TERMS`` + 1 terms in
    the resummed form (3.17, 4.15-4.16), joined below xi = s - 2 =
    ``XI_JOIN`` to the near-contact forms (:func:`near_contact_resistance`).
    Converged to 1e-10 for s >= 2.15; within ~1e-5 of the infinite sum near
    contact (module docstring).

    Parameters
    ----------
    s : float or (n,) float array
        Centre distance r/a, > 2 (may be inf).

    Returns
    -------
    X11A, X12A, Y11A, Y12A : float, or four (n,) float arrays
        In units of 6 pi mu a: F1 = X11A U1 + X12A U2 along the line of
        centres, Y for the perpendicular directions (no rotation).

    Raises
    ------
    ValueError
        If any s <= 2 or NaN, or s has more than one dimension.
    """
    return _series_resistance(s, _B_X, _B_Y, NEAR_CONTACT_A, NEAR_CONTACT_B, XI_JOIN)


def near_contact_resistance(s):
    """Near-contact forms of X11A, X12A, Y11A, Y12A (JO 1984 eqs. 3.17, 4.15-4.16).

    X11A = 1/(4 xi) + (9/40) ln(1/xi) + A_X11 + (3/112) xi ln(1/xi) + B_X11 xi,
    X12A = -[1/(4 xi) + (9/40) ln(1/xi) + (3/112) xi ln(1/xi)] + A_X12 + B_X12 xi,
    Y11A = (1/6) ln(1/xi) + A_Y11 + B_Y11 xi, Y12A = -(1/6) ln(1/xi) + A_Y12 + B_Y12 xi,
    xi = s - 2, with A = ``NEAR_CONTACT_A`` and B = ``NEAR_CONTACT_B`` from the
    series of this module (see the module docstring for how A compares with
    the published 0.995419, -0.350153, 0.998317, -0.273652).

    Parameters
    ----------
    s : float or (n,) float array
        Centre distance r/a, > 2. Against the series: 1e-9 at s - 2 = 1e-4,
        8e-8 at 1e-3 (the next terms are O(xi^2 ln xi)).

    Returns
    -------
    X11A, X12A, Y11A, Y12A : float, or four (n,) float arrays
        In units of 6 pi mu a.
    """
    return _series_resistance(s, _B_X, _B_Y, NEAR_CONTACT_A, NEAR_CONTACT_B, math.inf)


def rpy_inverse_scalars(s):
    """Scalars of the inverse two-sphere Rotne-Prager-Yamakawa mobility.

    Inverse of the two-sphere RPY mobility: XA11 = 4 s^6/Dx, XA12 = -2 s^3 (3 s^2 - 2)/Dx,
    Dx = 4 s^6 - (3 s^2 - 2)^2; YA11 = 16 s^6/Dy, YA12 = -4 s^3 (3 s^2 + 2)/Dy,
    Dy = 16 s^6 - 9 s^4 - 12 s^2 - 4: the inverse of [[1, x], [x, 1]] with the
    RPY pair mobilities x = 3/(2s) - 1/s^3 and 3/(4s) + 1/(2s^3). This is the
    far-field two-body part that Stokesian dynamics (Brady & Bossis 1988)
    subtracts from the exact two-sphere resistance.

    Parameters
    ----------
    s : float or (n,) float array
        Centre distance r/a, >= 2 (the non-overlapping RPY form).

    Returns
    -------
    XA11, XA12, YA11, YA12 : float, or four (n,) float arrays
        In units of 6 pi mu a.
    """
    arr, scalar = _as_distance_array(s, "s", strict=False)
    with np.errstate(invalid="ignore"):
        s2 = arr * arr
        s3 = s2 * arr
        s6 = s3 * s3
        u = 3.0 * s2 - 2.0
        dx = 4.0 * s6 - u * u
        dy = 16.0 * s6 - 9.0 * s2 * s2 - 12.0 * s2 - 4.0
        out = np.stack([4.0 * s6 / dx, -2.0 * s3 * u / dx,
                        16.0 * s6 / dy, -4.0 * s3 * (3.0 * s2 + 2.0) / dy])
    inf = np.isinf(arr)
    if inf.any():
        out[:, inf] = np.array([1.0, 0.0, 1.0, 0.0])[:, None]
    if scalar:
        return tuple(float(v) for v in out[:, 0])
    return out[0], out[1], out[2], out[3]


# Singular parts removed before tabulating: X11 gets +sx, X12 -sx, Y11 +sy,
# Y12 -sy with sx = g1/xi + g2 ln(1/xi) + g3 xi ln(1/xi), sy = g2_Y ln(1/xi).
_U0 = math.log(XI_JOIN)
_N_INT = int(math.ceil((math.log(S_TABLE_MAX - 2.0) - _U0) / _TABLE_STEP))
_H = (math.log(S_TABLE_MAX - 2.0) - _U0) / _N_INT
_INV_H = 1.0 / _H


def _build_table():
    """Per-interval cubics of the smooth remainder D(u), u = ln(s - 2).

    D = [exact - RPY inverse - singular part] for (X11, X12, Y11, Y12). Each
    interval [u_i, u_i + h] gets the cubic through D at t = 0, 1/3, 2/3, 1
    (C0 at the nodes; error ~ 5e-4 h^4 max|D''''|). Returns (n_int, 4, 4):
    [interval, function, coefficient of t^0..t^3], t = (u - u_i)/h.
    """
    t_nodes = np.arange(3 * _N_INT + 1) / 3.0
    xi_nom = np.exp(_U0 + _H * t_nodes)
    s = 2.0 + xi_nom
    xi = s - 2.0  # the gap the fast path will see for this s
    ex = _series_kernel(s, _B_X, _B_Y, NEAR_CONTACT_A, NEAR_CONTACT_B, 0.0)
    rp = np.stack(rpy_inverse_scalars(s))
    lg = -np.log(xi)
    sx = G1_X / xi + G2_X * lg + G3_X * xi * lg
    sy = G2_Y * lg
    d = ex - rp - np.stack([sx, -sx, sy, -sy])  # (4, 3 n + 1)
    vals = np.stack([d[:, 0:-1:3], d[:, 1::3], d[:, 2::3], d[:, 3::3]], axis=-1)  # (4, n, 4)
    tt = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])
    vinv = np.linalg.inv(np.vander(tt, 4, increasing=True))
    coef = vals @ vinv.T  # (4, n, 4): coefficients of t^0..t^3
    return np.ascontiguousarray(coef.transpose(1, 0, 2))


_LUB_TABLE = _build_table()
_AX11, _AX12, _AY11, _AY12 = (float(v) for v in NEAR_CONTACT_A)
_BX11, _BX12, _BY11, _BY12 = (float(v) for v in NEAR_CONTACT_B)


@njit(cache=True, inline="always")
def _table_remainder(xi):
    """Interpolated D(ln xi) for (X11, X12, Y11, Y12), xi >= XI_JOIN."""
    u = math.log(xi)
    x = (u - _U0) * _INV_H
    i = int(x)
    if i > _N_INT - 1:
        i = _N_INT - 1
    t = x - i
    c = _LUB_TABLE[i]
    d0 = c[0, 0] + t * (c[0, 1] + t * (c[0, 2] + t * c[0, 3]))
    d1 = c[1, 0] + t * (c[1, 1] + t * (c[1, 2] + t * c[1, 3]))
    d2 = c[2, 0] + t * (c[2, 1] + t * (c[2, 2] + t * c[2, 3]))
    d3 = c[3, 0] + t * (c[3, 1] + t * (c[3, 2] + t * c[3, 3]))
    return u, d0, d1, d2, d3


@njit(cache=True)
def lub_correction(s, gap_min):
    """Lubrication correction exact - RPY inverse of one pair (fast path).

    Brady & Bossis (1988): R2B_exact - R2B_inf with R2B_exact from Jeffrey &
    Onishi (1984) (:func:`two_sphere_resistance`) and R2B_inf the inverse RPY
    pair mobility (:func:`rpy_inverse_scalars`), evaluated at the gap
    xi = max(s - 2, gap_min), so never at contact; an overlapping pair (s < 2,
    which ``contact="paper"`` allows) is evaluated as touching, at the floor.
    For xi >= XI_JOIN it adds
    the analytic singular terms (1/xi, ln(1/xi), xi ln(1/xi)) to a cubic
    table of the smooth remainder in ln(xi) (error < 1e-8 against the exact
    function); below, it uses the near-contact forms.

    Parameters
    ----------
    s : float
        Centre distance r/a.
    gap_min : float
        Gap floor in units of a; max(s - 2, gap_min) must be > 0.

    Returns
    -------
    dX11, dX12, dY11, dY12 : float
        In units of 6 pi mu a; all zero for s >= S_TABLE_MAX.

    Raises
    ------
    ValueError
        If max(s - 2, gap_min) is not > 0 (or s is NaN).
    """
    if s >= S_TABLE_MAX:
        return 0.0, 0.0, 0.0, 0.0
    xi = s - 2.0
    if xi < gap_min:
        xi = gap_min
    if not xi > 0.0:
        raise ValueError("lub_correction: the gap max(s - 2, gap_min) must be > 0")
    r11x, r12x, r11y, r12y = _rpy_inverse(2.0 + xi)
    if xi < XI_JOIN:
        lg = -math.log(xi)
        sx = G1_X / xi + G2_X * lg + G3_X * xi * lg
        sy = G2_Y * lg
        return (sx + _AX11 + _BX11 * xi - r11x, -sx + _AX12 + _BX12 * xi - r12x,
                sy + _AY11 + _BY11 * xi - r11y, -sy + _AY12 + _BY12 * xi - r12y)
    u, d0, d1, d2, d3 = _table_remainder(xi)
    lg = -u
    sx = G1_X / xi + G2_X * lg + G3_X * xi * lg
    sy = G2_Y * lg
    return d0 + sx, d1 - sx, d2 + sy, d3 - sy


@njit(cache=True)
def self_image_correction(s):
    """Lubrication correction of a sphere and its own periodic image.

    The two move together, so only (X11A + X12A) - (XA11 + XA12) and the
    same for Y enter: each term alone is singular at the self-image's
    contact gap 0 (inf or NaN), their sum is finite. The singular terms
    (1/xi, ln(1/xi), xi ln(1/xi)) cancel analytically between 11 and 12 and
    are never evaluated: for xi = s - 2 >= XI_JOIN the two tabulated smooth
    remainders are added, below the near-contact constants and slopes,
    (A11 + A12) + (B11 + B12) xi. Finite at s = 2 exactly (contact, e.g.
    Ly = 2).

    Parameters
    ----------
    s : float
        Distance to the image, r/a, >= 2.

    Returns
    -------
    dXsum, dYsum : float
        In units of 6 pi mu a; zero for s >= S_TABLE_MAX.

    Raises
    ------
    ValueError
        If s < 2 or NaN.
    """
    if s >= S_TABLE_MAX:
        return 0.0, 0.0
    xi = s - 2.0
    if not xi >= 0.0:
        raise ValueError("self_image_correction: s must be >= 2 (images cannot overlap)")
    r11x, r12x, r11y, r12y = _rpy_inverse(s)
    if xi < XI_JOIN:
        return ((_AX11 + _AX12) + (_BX11 + _BX12) * xi - (r11x + r12x),
                (_AY11 + _AY12) + (_BY11 + _BY12) * xi - (r11y + r12y))
    u, d0, d1, d2, d3 = _table_remainder(xi)
    return d0 + d1, d2 + d3
