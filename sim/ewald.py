"""Periodic Rotne-Prager-Yamakawa mobility by Beenakker's Ewald sum.

The far field of the simulation core. Units: length in the
sphere radius a = 1, mobility in 1/(6 pi mu a), so the free single-sphere
mobility is 1.

Free-space RPY tensor of two equal spheres at separation r = |r| r_hat
(Rotne & Prager, J. Chem. Phys. 50, 4831, 1969; Yamakawa, J. Chem. Phys. 53,
436, 1970):

- far form, r >= 2:  M = 3/(4r) (I + r_hat r_hat) + 1/(2r^3) (I - 3 r_hat r_hat)
- overlap form, r < 2:  M = (1 - 9r/32) I + (3r/32) r_hat r_hat

Beenakker (J. Chem. Phys. 85, 1581, 1986) splits the lattice sum of the far
form with a parameter xi (units 1/a) into

- a real-space part, eq. (A) below, summed over images r = d + n, n in the
  cell lattice, decaying like exp(-xi^2 r^2);
- a reciprocal-space part summed over k = 2 pi (m_x/Lx, m_y/Ly, m_z/Lz),
  k != 0 (the k = 0 term is left out: zero mean volume flux),
  M2(k) = (1 - k^2/3)(1 + k^2/(4 xi^2) + k^4/(8 xi^4))
          (6 pi / (k^2 V)) exp(-k^2/(4 xi^2)) (I - k_hat k_hat),
  entering as M2(k) cos(k . d);
- the self term (1 - 6 xi/sqrt(pi) + 40 xi^3/(3 sqrt(pi))) I.

Real-space part (A), with u = xi r and E = exp(-u^2)/sqrt(pi),
M1(r) = A(r) I + B(r) r_hat r_hat:

    A = erfc(u) (3/(4r) + 1/(2r^3))
        + E (4 xi^7 r^4 + 3 xi^3 r^2 - 20 xi^5 r^2 - 9 xi/2 + 14 xi^3 + xi/r^2)
    B = erfc(u) (3/(4r) - 3/(2r^3))
        + E (-4 xi^7 r^4 - 3 xi^3 r^2 + 16 xi^5 r^2 + 3 xi/2 - 2 xi^3 - 3 xi/r^2)

The same expressions appear in public Ewald-RPY codes (e.g. a MATLAB
``rpy_ewald``); the tests check them against the exact single-sphere result
in a cubic cell, 1 - 2.8372974794806/L + (4 pi/3)/L^3, for several xi.

The periodic mobility of N spheres is then, block (i, j) of the (3N, 3N)
matrix: the self tensor on the diagonal, the periodic far-form pair tensor
off it, plus the overlap correction (overlap form minus far form) for every
image of a pair closer than 2. The factor (1 - k^2/3) in M2 is the Fourier
weight of the far form; the overlap corrections turn it into the full RPY
weight (sin k / k)^2 of the surface-averaged Oseen tensor, so the matrix is
(1/V) sum_k (6 pi/k^2)(sin k/k)^2 (I - k_hat k_hat) e^{i k.(r_i - r_j)}, a
sum of positive semi-definite terms: symmetric positive definite in practice
for any configuration, overlapping or not.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from .cell import minimum_image, minimum_image_array

__all__ = [
    "ewald_parameters",
    "periodic_pair_tensors",
    "periodic_pair_remainder",
    "periodic_self_tensor",
    "periodic_mobility",
    "rpy_far",
    "rpy_overlap_correction",
]

_SQRT_PI = math.sqrt(math.pi)

#: Tolerances below this are pointless in double precision and are raised to it.
_TOL_FLOOR = 1e-16

#: Below u = xi r the real-space kernel minus the far form is evaluated from its
#: Taylor series: the closed form cancels 1/r^3 terms and loses eps/u^3.
_U_SERIES = 0.3

# Taylor coefficients, in powers of u^2 (u^0, u^2, ..., u^18), of
# sqrt(pi) [M1(r) - far(r)]: A part = xi * P_A1(u^2) + xi^3 * P_A3(u^2),
# B part likewise. Derived symbolically (sympy series of eq. (A) minus the far
# form); the u^0 term of A is the self term minus 1, as it must be.
_CA1 = np.array([-6.0, 8.0, -27 / 5, 16 / 7, -25 / 36, 9 / 55, -49 / 1560,
                 8 / 1575, -27 / 38080, 5 / 57456])
_CA3 = np.array([40 / 3, -168 / 5, 216 / 7, -440 / 27, 65 / 11, -21 / 13,
                 238 / 675, -38 / 595, 3 / 304, -253 / 190512])
_CB1 = np.array([0.0, -4.0, 18 / 5, -12 / 7, 5 / 9, -3 / 22, 7 / 260,
                 -1 / 225, 3 / 4760, -1 / 12768])
_CB3 = np.array([0.0, 84 / 5, -144 / 7, 110 / 9, -52 / 11, 35 / 26,
                 -68 / 225, 19 / 340, -1 / 114, 253 / 211680])

# Rough relative cost of one real-space term (erfc + exp) against one
# reciprocal-space term (two complex products), measured with numba; used
# only to pick xi.
_REAL_TERM_COST = 8.0


# --------------------------------------------------------------------------
# scalar kernels (njit)
# --------------------------------------------------------------------------

@njit(cache=True)
def _far_coeffs(r):
    """Far-form RPY coefficients (A, B) of A I + B r_hat r_hat, r > 0 (Rotne-Prager 1969)."""
    ri = 1.0 / r
    ri3 = ri * ri * ri
    return 0.75 * ri + 0.5 * ri3, 0.75 * ri - 1.5 * ri3


@njit(cache=True)
def _overlap_coeffs(r):
    """Overlap-form RPY coefficients (A, B) for r < 2 (Rotne-Prager 1969)."""
    return 1.0 - 9.0 * r / 32.0, 3.0 * r / 32.0


@njit(cache=True)
def _real_coeffs(r, xi):
    """Beenakker (1986) real-space coefficients (A, B) of M1(r; xi), r > 0, eq. (A) of the module doc."""
    xi2 = xi * xi
    xi3 = xi2 * xi
    xi5 = xi3 * xi2
    xi7 = xi5 * xi2
    r2 = r * r
    r4 = r2 * r2
    ri = 1.0 / r
    ri2 = ri * ri
    ri3 = ri2 * ri
    ec = math.erfc(xi * r)
    e = math.exp(-xi2 * r2) / _SQRT_PI
    a = (0.75 * ri + 0.5 * ri3) * ec + (4.0 * xi7 * r4 + 3.0 * xi3 * r2 - 20.0 * xi5 * r2
                                       - 4.5 * xi + 14.0 * xi3 + xi * ri2) * e
    b = (0.75 * ri - 1.5 * ri3) * ec + (-4.0 * xi7 * r4 - 3.0 * xi3 * r2 + 16.0 * xi5 * r2
                                       + 1.5 * xi - 2.0 * xi3 - 3.0 * xi * ri2) * e
    return a, b


@njit(cache=True)
def _horner(c, v):
    s = 0.0
    for i in range(c.shape[0] - 1, -1, -1):
        s = s * v + c[i]
    return s


@njit(cache=True)
def _real_minus_far_coeffs(r, xi):
    """Coefficients (A, B) of M1(r; xi) - far(r), finite as r -> 0 (limit: self term - 1).

    Beenakker (1986) eq. (A) minus the RPY far form; for u = xi r < 0.3 from
    the Taylor series through u^18 (truncation below 1e-16 xi^3), else closed form.
    """
    u = xi * r
    if u < _U_SERIES:
        v = u * u
        xi3 = xi * xi * xi
        a = (xi * _horner(_CA1, v) + xi3 * _horner(_CA3, v)) / _SQRT_PI
        b = (xi * _horner(_CB1, v) + xi3 * _horner(_CB3, v)) / _SQRT_PI
        return a, b
    a1, b1 = _real_coeffs(r, xi)
    af, bf = _far_coeffs(r)
    return a1 - af, b1 - bf


@njit(cache=True)
def rpy_far(d):
    """Free-space RPY far-form tensor of one pair (Rotne & Prager 1969).

    Parameters
    ----------
    d : ndarray, shape (3,)
        Separation r_i - r_j in units of a, |d| > 0.

    Returns
    -------
    ndarray, shape (3, 3)
        3/(4r)(I + r_hat r_hat) + 1/(2r^3)(I - 3 r_hat r_hat), in 1/(6 pi mu a),
        whatever |d| (also for |d| < 2).
    """
    r = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    a, b = _far_coeffs(r)
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = b * d[i] * d[j] / (r * r)
        out[i, i] += a
    return out


@njit(cache=True)
def rpy_overlap_correction(d):
    """RPY overlap form minus far form of one pair (Rotne & Prager 1969); zero for |d| >= 2.

    Parameters
    ----------
    d : ndarray, shape (3,)
        Separation in units of a, |d| > 0.

    Returns
    -------
    ndarray, shape (3, 3)
        (1 - 9r/32) I + (3r/32) r_hat r_hat - far(d) for r < 2, else 0; in 1/(6 pi mu a).
        Continuous at r = 2 (both forms agree there).
    """
    out = np.zeros((3, 3))
    r = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if r >= 2.0:
        return out
    ao, bo = _overlap_coeffs(r)
    af, bf = _far_coeffs(r)
    a = ao - af
    b = bo - bf
    for i in range(3):
        for j in range(3):
            out[i, j] = b * d[i] * d[j] / (r * r)
        out[i, i] += a
    return out


# --------------------------------------------------------------------------
# lattice-sum kernels (njit)
# --------------------------------------------------------------------------

@njit(cache=True)
def _real_sum(d, box, xi, rc, overlap, origin, out):
    """Real-space Ewald sum, Beenakker (1986), over images d[m] + n of every separation.

    Adds sum over |d + n| < rc of M1(d + n; xi) to ``out`` (M, 3, 3)
    (upper triangle only). With ``overlap``, every image closer than 2 also
    gets the RPY overlap correction; inside rc it is added together with M1
    as (M1 - far) + overlap, which stays exact as r -> 0. The image n = 0
    (d itself): ``origin`` = 0 adds it like the others, 1 leaves it out (the
    sphere itself, d = 0), 2 adds it minus the far form, M1 - far if inside
    rc, else -far (the smooth remainder; d must be the minimum image).
    """
    lx, ly, lz = box[0], box[1], box[2]
    rmax = max(rc, 2.0) if overlap else rc
    rmax2 = rmax * rmax
    rc2 = rc * rc
    for m in range(d.shape[0]):
        dx, dy, dz = d[m, 0], d[m, 1], d[m, 2]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        s4 = 0.0
        s5 = 0.0
        nx0 = int(math.ceil((-rmax - dx) / lx))
        nx1 = int(math.floor((rmax - dx) / lx))
        for nx in range(nx0, nx1 + 1):
            x = dx + nx * lx
            remx = rmax2 - x * x
            if remx < 0.0:
                continue
            ylim = math.sqrt(remx)
            ny0 = int(math.ceil((-ylim - dy) / ly))
            ny1 = int(math.floor((ylim - dy) / ly))
            for ny in range(ny0, ny1 + 1):
                y = dy + ny * ly
                remy = remx - y * y
                if remy < 0.0:
                    continue
                zlim = math.sqrt(remy)
                nz0 = int(math.ceil((-zlim - dz) / lz))
                nz1 = int(math.floor((zlim - dz) / lz))
                for nz in range(nz0, nz1 + 1):
                    z = dz + nz * lz
                    r2 = x * x + y * y + z * z
                    if r2 >= rmax2:
                        continue
                    if origin != 0 and nx == 0 and ny == 0 and nz == 0:
                        continue
                    r = math.sqrt(r2)
                    close = overlap and r < 2.0
                    if r2 < rc2:
                        if close:
                            a, b = _real_minus_far_coeffs(r, xi)
                            ao, bo = _overlap_coeffs(r)
                            a += ao
                            b += bo
                        else:
                            a, b = _real_coeffs(r, xi)
                    else:
                        # only reached for overlapping images beyond rc
                        ao, bo = _overlap_coeffs(r)
                        af, bf = _far_coeffs(r)
                        a = ao - af
                        b = bo - bf
                    # b r_hat r_hat -> 0 at coincident centres (b = O(r^2) there)
                    b = b / r2 if r2 > 0.0 else 0.0
                    s0 += a + b * x * x
                    s1 += a + b * y * y
                    s2 += a + b * z * z
                    s3 += b * x * y
                    s4 += b * x * z
                    s5 += b * y * z
        if origin == 2:
            r2 = dx * dx + dy * dy + dz * dz
            r = math.sqrt(r2)
            if r < rc:
                a, b = _real_minus_far_coeffs(r, xi)
            else:
                af, bf = _far_coeffs(r)
                a = -af
                b = -bf
            b = b / r2 if r2 > 0.0 else 0.0
            s0 += a + b * dx * dx
            s1 += a + b * dy * dy
            s2 += a + b * dz * dz
            s3 += b * dx * dy
            s4 += b * dx * dz
            s5 += b * dy * dz
        out[m, 0, 0] += s0
        out[m, 1, 1] += s1
        out[m, 2, 2] += s2
        out[m, 0, 1] += s3
        out[m, 0, 2] += s4
        out[m, 1, 2] += s5


@njit(cache=True)
def _recip_sum(d, box, kidx, kten, out):
    """Reciprocal-space Ewald sum, Beenakker (1986): sum_k M2(k) cos(k . d[m]).

    ``kidx`` (nk, 3) integer lattice indices of one k of each +-k pair,
    ``kten`` (nk, 6) the weights 2 M2(k) as (xx, yy, zz, xy, xz, yz).
    cos(k . d) = Re(e^{i mx tx} e^{i my ty} e^{i mz tz}), t = 2 pi d / L, from
    per-separation tables of cos and sin (one trig call per index, not per k).
    Adds to the upper triangle of ``out`` (M, 3, 3).
    """
    nk = kidx.shape[0]
    if nk == 0:
        return
    mx = 0
    my = 0
    mz = 0
    for q in range(nk):
        mx = max(mx, abs(kidx[q, 0]))
        my = max(my, abs(kidx[q, 1]))
        mz = max(mz, abs(kidx[q, 2]))
    cx = np.empty(2 * mx + 1)
    sx = np.empty(2 * mx + 1)
    cy = np.empty(2 * my + 1)
    sy = np.empty(2 * my + 1)
    cz = np.empty(2 * mz + 1)
    sz = np.empty(2 * mz + 1)
    two_pi = 2.0 * math.pi
    for m in range(d.shape[0]):
        tx = two_pi * d[m, 0] / box[0]
        ty = two_pi * d[m, 1] / box[1]
        tz = two_pi * d[m, 2] / box[2]
        for i in range(-mx, mx + 1):
            cx[i + mx] = math.cos(i * tx)
            sx[i + mx] = math.sin(i * tx)
        for i in range(-my, my + 1):
            cy[i + my] = math.cos(i * ty)
            sy[i + my] = math.sin(i * ty)
        for i in range(-mz, mz + 1):
            cz[i + mz] = math.cos(i * tz)
            sz[i + mz] = math.sin(i * tz)
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        s4 = 0.0
        s5 = 0.0
        for q in range(nk):
            ix = kidx[q, 0] + mx
            iy = kidx[q, 1] + my
            iz = kidx[q, 2] + mz
            re = cx[ix] * cy[iy] - sx[ix] * sy[iy]
            im = cx[ix] * sy[iy] + sx[ix] * cy[iy]
            c = re * cz[iz] - im * sz[iz]
            s0 += c * kten[q, 0]
            s1 += c * kten[q, 1]
            s2 += c * kten[q, 2]
            s3 += c * kten[q, 3]
            s4 += c * kten[q, 4]
            s5 += c * kten[q, 5]
        out[m, 0, 0] += s0
        out[m, 1, 1] += s1
        out[m, 2, 2] += s2
        out[m, 0, 1] += s3
        out[m, 0, 2] += s4
        out[m, 1, 2] += s5


@njit(cache=True)
def _symmetrize_upper(out):
    for m in range(out.shape[0]):
        out[m, 1, 0] = out[m, 0, 1]
        out[m, 2, 0] = out[m, 0, 2]
        out[m, 2, 1] = out[m, 1, 2]


@njit(cache=True)
def _pair_kernel(d, box, xi, rc, kidx, kten, overlap, origin):
    """Periodic pair tensors (M, 3, 3): real + reciprocal sums (+ overlap corrections);
    ``origin`` as in :func:`_real_sum`."""
    out = np.zeros((d.shape[0], 3, 3))
    _real_sum(d, box, xi, rc, overlap, origin, out)
    _recip_sum(d, box, kidx, kten, out)
    _symmetrize_upper(out)
    return out


@njit(cache=True)
def _assemble(pos, box, xi, rc, kidx, kten, self_t):
    """(3N, 3N) periodic RPY mobility from wrapped positions (N, 3); see periodic_mobility."""
    n = pos.shape[0]
    npair = n * (n - 1) // 2
    d = np.empty((npair, 3))
    q = 0
    for i in range(n):
        for j in range(i + 1, n):
            for c in range(3):
                d[q, c] = minimum_image(pos[i, c] - pos[j, c], box[c])
            q += 1
    pt = _pair_kernel(d, box, xi, rc, kidx, kten, True, 0)
    mob = np.zeros((3 * n, 3 * n))
    for i in range(n):
        for a in range(3):
            for b in range(3):
                mob[3 * i + a, 3 * i + b] = self_t[a, b]
    q = 0
    for i in range(n):
        for j in range(i + 1, n):
            for a in range(3):
                for b in range(3):
                    # M_ij(d) is symmetric in (a, b) and even in d
                    mob[3 * i + a, 3 * j + b] = pt[q, a, b]
                    mob[3 * j + b, 3 * i + a] = pt[q, a, b]
            q += 1
    return mob


# --------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------

def _check_box(box):
    try:
        b = np.asarray(box, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"box must be three numbers (Lx, Ly, Lz), got {box!r}") from None
    if b.shape != (3,):
        raise ValueError(f"box must have shape (3,) = (Lx, Ly, Lz), got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"box sides must be finite, got {box!r}")
    if np.any(b < 2.0):
        raise ValueError(f"box sides must each be >= 2 (a sphere diameter), got {box!r}")
    return b


def _check_tol(tol):
    try:
        t = float(tol)
    except (TypeError, ValueError):
        raise ValueError(f"tol must be a number in (0, 1), got {tol!r}") from None
    if not 0.0 < t < 1.0:  # also rejects nan
        raise ValueError(f"tol must lie in (0, 1), got {tol!r}")
    return max(t, _TOL_FLOOR)


def _check_xi(xi):
    if xi is None:
        return None
    try:
        x = float(xi)
    except (TypeError, ValueError):
        raise ValueError(f"xi must be a positive number or None, got {xi!r}") from None
    if not (math.isfinite(x) and x > 0.0):
        raise ValueError(f"xi must be a positive finite number (units 1/a) or None, got {xi!r}")
    return x


def _check_points(name, x):
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape (M, 3)") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (M, 3), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (found nan or inf)")
    return np.ascontiguousarray(a)


# --------------------------------------------------------------------------
# cut-offs and splitting parameter
# --------------------------------------------------------------------------

def _real_coeffs_np(r, xi):
    """Vectorised numpy twin of :func:`_real_coeffs` (Beenakker 1986, eq. (A))."""
    from scipy.special import erfc
    r = np.asarray(r, dtype=float)
    xi2, xi3 = xi * xi, xi ** 3
    xi5, xi7 = xi3 * xi2, xi3 * xi2 * xi2
    r2 = r * r
    ec = erfc(xi * r)
    e = np.exp(-xi2 * r2) / _SQRT_PI
    a = (0.75 / r + 0.5 / r ** 3) * ec + (4 * xi7 * r2 * r2 + 3 * xi3 * r2 - 20 * xi5 * r2
                                         - 4.5 * xi + 14 * xi3 + xi / r2) * e
    b = (0.75 / r - 1.5 / r ** 3) * ec + (-4 * xi7 * r2 * r2 - 3 * xi3 * r2 + 16 * xi5 * r2
                                         + 1.5 * xi - 2 * xi3 - 3 * xi / r2) * e
    return a, b


def _recip_weight_np(k, xi, volume):
    """Beenakker (1986) reciprocal-space scalar weight of (I - k_hat k_hat), k > 0."""
    q = (k / xi) ** 2
    return ((1.0 - k * k / 3.0) * (1.0 + 0.25 * q + 0.125 * q * q)
            * 6.0 * np.pi / (k * k * volume) * np.exp(-0.25 * q))


def _count_derivative(x, spacings):
    """d/dx of prod_i (2x/s_i + 1): a smooth upper estimate of the number of
    lattice points (spacings s_i) inside radius x, exact in the 1-, 2- and 3-D
    regimes of an elongated cell up to a factor 4/pi or 6/pi."""
    f = [2.0 * x / s + 1.0 for s in spacings]
    return ((2.0 / spacings[0]) * f[1] * f[2] + (2.0 / spacings[1]) * f[0] * f[2]
            + (2.0 / spacings[2]) * f[0] * f[1])


def _cutoff(x, g, spacings, tol):
    """Smallest grid x where the tail estimate g(x) + int_x^inf g dN falls below tol.

    ``g`` is made non-increasing first (running maximum from the right), so
    the estimate bounds the neglected terms of any shifted lattice: the first
    neglected image may lie right at the cut-off (term g), the rest are
    counted with the smooth lattice-point density dN/dx.
    """
    g = np.maximum.accumulate(np.abs(g)[::-1])[::-1]
    w = g * _count_derivative(x, spacings)
    tail = np.zeros_like(x)
    tail[:-1] = np.cumsum((0.5 * (w[1:] + w[:-1]) * np.diff(x))[::-1])[::-1]
    tail += g
    ok = np.nonzero(tail < _SAFETY * tol)[0]
    return float(x[ok[0]]) if ok.size else float(x[-1])


_N_GRID = 3000

#: The smooth count misses the coherent sum over the unshifted lattice (self
#: term) by a factor of a few; the cut-offs aim this much below tol.
_SAFETY = 0.1


def _cutoffs(box, tol, xi):
    """(r_cut, k_cut) for splitting parameter xi (Beenakker 1986 kernels)."""
    box = np.asarray(box, dtype=float)
    volume = float(np.prod(box))
    # erfc(12) ~ 1e-64 and exp(-144): both ends of the grids are far below any tol
    r = np.linspace(12.0 / xi / _N_GRID, 12.0 / xi, _N_GRID)
    a, b = _real_coeffs_np(r, xi)
    g_r = np.maximum(np.abs(a), np.abs(a + b))
    r_cut = _cutoff(r, g_r, box, tol)
    k = np.linspace(24.0 * xi / _N_GRID, 24.0 * xi, _N_GRID)
    g_k = np.abs(_recip_weight_np(k, xi, volume))
    k_cut = _cutoff(k, g_k, 2.0 * np.pi / box, tol)
    return r_cut, k_cut


def _count_k(box, k_cut):
    """Number of reciprocal lattice vectors with 0 < |k| < k_cut."""
    g = 2.0 * np.pi / np.asarray(box, dtype=float)
    mx = np.arange(-int(k_cut / g[0]), int(k_cut / g[0]) + 1)
    my = np.arange(-int(k_cut / g[1]), int(k_cut / g[1]) + 1)
    rem = k_cut ** 2 - (mx[:, None] * g[0]) ** 2 - (my[None, :] * g[1]) ** 2
    rem = rem[rem > 0]
    nz = 2 * np.floor(np.sqrt(rem) / g[2] - 1e-12) + 1
    return int(nz.sum()) - 1


def _cost(box, tol, xi):
    r_cut, k_cut = _cutoffs(box, tol, xi)
    n_real = 4.0 / 3.0 * np.pi * r_cut ** 3 / float(np.prod(box))  # mean over shifts
    n_k = 0.5 * _count_k(box, k_cut)
    return _REAL_TERM_COST * n_real + n_k


#: refuse splitting parameters whose sums would need more terms than this
MAX_LATTICE_TERMS = 5e6


@lru_cache(maxsize=64)
def _parameters_cached(box_t, tol, xi):
    box = np.array(box_t)
    if xi is None:
        # cost is smooth in log xi on this scale; a grid scan is robust
        scale = float(np.prod(box)) ** (1.0 / 3.0)
        grid = np.geomspace(0.1, 30.0, 61) / scale
        costs = [_cost(box, tol, x) for x in grid]
        i = int(np.argmin(costs))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        fine = np.geomspace(lo, hi, 21)
        costs = [_cost(box, tol, x) for x in fine]
        xi = float(fine[int(np.argmin(costs))])
    r_cut, k_cut = _cutoffs(box, tol, xi)
    n_real = float(np.prod(2.0 * r_cut / box + 1.0))
    n_recip = 0.5 * float(np.prod(2.0 * k_cut * box / (2.0 * np.pi) + 1.0))
    if max(n_real, n_recip) > MAX_LATTICE_TERMS:
        side = "real-space images" if n_real > n_recip else "reciprocal vectors"
        raise ValueError(
            f"xi = {xi:g} 1/a needs ~{max(n_real, n_recip):.2g} {side} per pair at tol {tol:g} "
            f"in this cell (limit {MAX_LATTICE_TERMS:.0e}); choose xi nearer "
            f"{math.sqrt(math.pi) / float(np.prod(box)) ** (1 / 3):.3g} or xi=None (automatic)")
    return xi, r_cut, k_cut


def ewald_parameters(box, tol=1e-10, xi=None):
    """Splitting parameter and cut-offs of Beenakker's (1986) Ewald sum.

    Parameters
    ----------
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz) in units of a, each >= 2.
    tol : float, optional
        Tolerance in (0, 1): the estimated sum of the neglected real- and
        reciprocal-space terms, each, stays below ``tol`` times the free
        single-sphere mobility (= 1 in these units). Values below 1e-16 are
        treated as 1e-16.
    xi : float, optional
        Splitting parameter in 1/a. If None, the xi that minimises the
        estimated number of lattice terms per pair (real-space terms weighted
        by their higher cost) for this box is chosen.

    Returns
    -------
    xi : float
        Splitting parameter, 1/a.
    r_cut : float
        Real-space cut-off radius, a.
    k_cut : float
        Reciprocal-space cut-off, 1/a.

    Notes
    -----
    The tail of each sum is estimated as g(c) + int_c^inf g(x) dN(x), where
    g is the non-increasing envelope of the operator norm of the term
    (M1(r; xi) or M2(k; xi)) and N(x) = prod_i (2x/s_i + 1) a smooth upper
    estimate of the number of lattice points (spacings s_i) within x; the
    first term allows for an image right at the cut-off. The results are cached.
    """
    b = _check_box(box)
    t = _check_tol(tol)
    x = _check_xi(xi)
    return _parameters_cached(tuple(float(v) for v in b), t, x)


@lru_cache(maxsize=64)
def _kspace_cached(box_t, xi, k_cut):
    """Half-space k list (one of each +-k pair), integer indices (nk, 3) and
    weights 2 M2(k) as (xx, yy, zz, xy, xz, yz) (nk, 6)."""
    box = np.array(box_t)
    g = 2.0 * np.pi / box
    mmax = [int(k_cut / gi) for gi in g]
    mx = np.arange(0, mmax[0] + 1)
    my = np.arange(-mmax[1], mmax[1] + 1)
    mz = np.arange(-mmax[2], mmax[2] + 1)
    m = np.stack(np.meshgrid(mx, my, mz, indexing="ij"), axis=-1).reshape(-1, 3)
    half = (m[:, 0] > 0) | ((m[:, 0] == 0) & (m[:, 1] > 0)) | (
        (m[:, 0] == 0) & (m[:, 1] == 0) & (m[:, 2] > 0))
    m = m[half]
    kv = m * g
    k = np.sqrt(np.sum(kv * kv, axis=1))
    keep = k < k_cut
    m, kv, k = m[keep], kv[keep], k[keep]
    w = 2.0 * _recip_weight_np(k, xi, float(np.prod(box)))
    kh = kv / k[:, None]
    ten = np.empty((m.shape[0], 6))
    ten[:, 0] = w * (1.0 - kh[:, 0] ** 2)
    ten[:, 1] = w * (1.0 - kh[:, 1] ** 2)
    ten[:, 2] = w * (1.0 - kh[:, 2] ** 2)
    ten[:, 3] = -w * kh[:, 0] * kh[:, 1]
    ten[:, 4] = -w * kh[:, 0] * kh[:, 2]
    ten[:, 5] = -w * kh[:, 1] * kh[:, 2]
    # small terms first: a little less rounding in the sum
    order = np.argsort(-k)
    return np.ascontiguousarray(m[order].astype(np.int64)), np.ascontiguousarray(ten[order])


def _setup(box, tol, xi):
    b = _check_box(box)
    t = _check_tol(tol)
    x = _check_xi(xi)
    box_t = tuple(float(v) for v in b)
    xi_, r_cut, k_cut = _parameters_cached(box_t, t, x)
    kidx, kten = _kspace_cached(box_t, xi_, k_cut)
    return b, xi_, r_cut, kidx, kten


def _wrap_min_image(d, box):
    return minimum_image_array(d, box)


# --------------------------------------------------------------------------
# public tensors
# --------------------------------------------------------------------------

def periodic_pair_tensors(d, box, tol=1e-10, xi=None):
    """Periodic far-form RPY pair mobility, Beenakker's (1986) Ewald sum.

    For each separation d = r_i - r_j: sum over all images n of the RPY far
    form at d + n (the far form for every image, even closer than 2; the
    overlap correction is :func:`rpy_overlap_correction`), k = 0 term left out.

    Parameters
    ----------
    d : array_like, shape (M, 3)
        Separations in units of a; any values (wrapped to the minimum image
        first), but none may coincide with a lattice point (d = 0 mod box),
        where the far form is singular.
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz), each >= 2.
    tol, xi : float, optional
        See :func:`ewald_parameters`.

    Returns
    -------
    ndarray, shape (M, 3, 3)
        Pair mobility tensors in 1/(6 pi mu a); symmetric, even in d.

    Notes
    -----
    The far form diverges like 1/(2 r^3) at d -> 0 mod box; a table near
    d = 0 should hold :func:`periodic_pair_remainder` instead. Numba kernel
    inside, serial: about 0.6 s for M = 10^5 in the 6 x 2 x 80 cell at tol 1e-10.
    """
    dd = _check_points("d", d)
    b, xi_, r_cut, kidx, kten = _setup(box, tol, xi)
    dd = _wrap_min_image(dd, b)
    if dd.shape[0] and np.min(np.sum(dd * dd, axis=1)) == 0.0:
        raise ValueError("d must not be a lattice vector (a zero separation mod box): "
                         "the far form is singular there")
    return _pair_kernel(dd, b, xi_, r_cut, kidx, kten, False, 0)


def periodic_pair_remainder(d, box, tol=1e-10, xi=None):
    """Smooth part of the periodic pair tensor: :func:`periodic_pair_tensors` minus
    :func:`rpy_far` of the minimum image of d (Beenakker 1986 Ewald sum).

    The far form of the nearest image is singular at d = 0; this remainder
    (all other images, the k-space part and the zero-flux back flow) is smooth
    over the whole cell and finite at d = 0, where it equals
    ``periodic_self_tensor(box) - I``. Meant for tables: tabulate this, add
    the analytic ``rpy_far`` of the nearest image back, then the overlap
    correction. Computed directly (M1 - far of the nearest image from its
    Taylor series when xi |d| < 0.3), not as a difference of large numbers.

    Parameters
    ----------
    d : array_like, shape (M, 3)
        Separations in units of a, any values (wrapped to the minimum image).
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz), each >= 2.
    tol, xi : float, optional
        See :func:`ewald_parameters`.

    Returns
    -------
    ndarray, shape (M, 3, 3)
        In 1/(6 pi mu a); symmetric.
    """
    dd = _check_points("d", d)
    b, xi_, r_cut, kidx, kten = _setup(box, tol, xi)
    dd = _wrap_min_image(dd, b)
    return _pair_kernel(dd, b, xi_, r_cut, kidx, kten, False, 2)


def periodic_self_tensor(box, tol=1e-10, xi=None):
    """Periodic RPY self mobility of one sphere, Beenakker (1986).

    Self term (1 - 6 xi/sqrt(pi) + 40 xi^3/(3 sqrt(pi))) I plus the real-space
    sum over the sphere's own images (n != 0) plus the reciprocal sum; i.e. 1
    for the sphere itself plus its images (which are never closer than 2 since
    every side is >= 2), k = 0 left out.

    Parameters
    ----------
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz), each >= 2.
    tol, xi : float, optional
        See :func:`ewald_parameters`.

    Returns
    -------
    ndarray, shape (3, 3)
        In 1/(6 pi mu a). Diagonal; isotropic only for a cubic cell. For a
        cube of side L it equals 1 - 2.8372974794806/L + (4 pi/3)/L^3.
    """
    b, xi_, r_cut, kidx, kten = _setup(box, tol, xi)
    return _self_from(b, xi_, r_cut, kidx, kten)


def _self_from(b, xi, r_cut, kidx, kten):
    out = np.zeros((1, 3, 3))
    _real_sum(np.zeros((1, 3)), b, xi, r_cut, False, 1, out)
    _recip_sum(np.zeros((1, 3)), b, kidx, kten, out)
    _symmetrize_upper(out)
    m0 = 1.0 - 6.0 * xi / _SQRT_PI + 40.0 * xi ** 3 / (3.0 * _SQRT_PI)
    return out[0] + m0 * np.eye(3)


def periodic_mobility(positions, box, tol=1e-10, xi=None):
    """Periodic RPY mobility matrix of N equal spheres (Beenakker 1986 Ewald sum).

    Self blocks (:func:`periodic_self_tensor`) on the diagonal, periodic
    far-form pair tensors (:func:`periodic_pair_tensors`) off it, plus the
    RPY overlap correction (Rotne & Prager 1969) for every image of a pair
    closer than 2. Symmetric positive definite.

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        Sphere centres in units of a; wrapped into the cell first.
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz), each >= 2.
    tol, xi : float, optional
        See :func:`ewald_parameters`.

    Returns
    -------
    ndarray, shape (3N, 3N)
        Mobility in 1/(6 pi mu a), ordering [x0, y0, z0, x1, ...]; velocity
        (in U0) = M @ force (in 6 pi mu a U0).

    Notes
    -----
    Images closer than 2 use the overlap form, evaluated as
    (M1 - far) + overlap with a series for M1 - far, so even coincident
    centres give a finite (singular) matrix.
    """
    pos = _check_points("positions", positions)
    b, xi_, r_cut, kidx, kten = _setup(box, tol, xi)
    pos = np.mod(pos, b)
    self_t = _self_from(b, xi_, r_cut, kidx, kten)
    return _assemble(pos, b, xi_, r_cut, kidx, kten, self_t)
