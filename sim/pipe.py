"""Terminal velocities in a long narrow periodic pipe at linear cost.

The cell is Lx x Ly x Lz with a small cross-section (Lx, Ly of a few radii)
and any length Lz; the spheres form a monolayer at y = 0 (in-plane degrees
of freedom x, z only, as in :mod:`sim.mobility`). Units: length a, mobility
1/(6 pi mu a), force 6 pi mu a U0.

Structure of the periodic RPY mobility this module relies on
--------------------------------------------------------------
Beenakker's (1986) lattice sum of the Rotne-Prager-Yamakawa tensor is, in
Fourier space, (1/V) sum_{k != 0} (6 pi / k^2) (sin k / k)^2 (I - k_hat k_hat)
e^{i k.d} (see :mod:`sim.ewald`). Split the wave vectors into those with
k_perp = (k_x, k_y) = 0 and the rest:

1. The mean mode (k_perp = 0, k = k_z e_z): I - k_hat k_hat has only xx and
   yy components, both equal to

       m(dz) = (6 pi / (Lx Ly Lz)) sum_{k_z = 2 pi j / Lz, j != 0}
               cos(k_z dz) (sin k_z / k_z)^2 / k_z^2.

   (sin k / k)^2 is the Fourier transform of the triangle f(s) =
   (2 - |s|)/4 on |s| < 2, and (1/Lz) sum cos(k dz) / k^2 is the zero-mean
   periodic Green's function of -d^2/dz^2, G(z) = z^2/(2 Lz) - |z|/2 + Lz/12
   on -Lz <= z <= Lz (a periodic Bernoulli polynomial). Hence, in closed
   form (:func:`mean_mode`),

       m(dz) = C [G(dz) + 1/(3 Lz) + q(dz)],   C = 6 pi / (Lx Ly),

   with q(z) = (|z| - h(z))/2 and h(z) = 2/3 + z^2/2 - |z|^3/12 for
   |z| < 2 (the triangle's smoothing), q = 0 for |z| >= 2. The polynomial
   part C [G + 1/(3 Lz)] couples every pair; its product with forces is
   exact and O(N) as the solution of a 1D periodic problem along the
   spheres sorted in z (below).

2. The rest, R(d) = M(d) - m(dz) e_xx, decays like exp(-2 pi |dz| /
   max(Lx, Ly)) (the smallest k_perp; the decay measured with
   :mod:`sim.ewald` is in the README, "Long pipes"). By Poisson summation
   R in a cell of length Lz is the sum over z-images of the R of an
   infinite pipe, so for Lz >= 2 z_cut one table over (dx, dz) serves every
   length (:class:`PipeTable`): it holds the smooth
   U(d) = R(d) - RPY_free(d) + C q(dz), i.e. the Ewald remainder after the
   nearest image's free RPY tensor (:func:`sim.ewald.periodic_pair_remainder`)
   minus the polynomial C [G + 1/(3 Lz)] of the cell it was computed in.
   The cut-off z_cut is where max |R| falls below the tolerance.

So M(d) = C [G(dz) + 1/(3 Lz)] e_xx (all pairs, exactly) +
[RPY_free(d) + U(d)] (pairs with |dz| < z_cut, the table).

Stokesian dynamics (Brady & Bossis 1988, force-only, as :mod:`sim.hydro`):
(M^-1 + L) v = F with L the lubrication corrections of :mod:`sim.resistance`
(pairs within r_lub, found among the same z-sorted neighbours). Without
M^-1, in the far-field forces G (v = M G):

    T G = F,   T G = G + L M G on a mobile sphere (fixed partners' v = 0),
               T G = (M G)_k on a fixed one (v_k = 0, its G free),

solved by right-preconditioned restarted GMRES (Saad & Schultz 1986) on the
exact T, applied without a matrix in O(N) (:func:`_apply_op`: the local
pairs, the lubrication pairs, and the mean mode by the running sums of its
1D problem, :func:`_mean_field`), until ||F - T G|| / ||F|| <= ``rtol``
(1e-10), or, where round-off makes that unreachable, until the backward
error is at most ``btol`` (below, "The round-off floor").
The preconditioner (as the near-field preconditioner of accelerated
Stokesian dynamics, Sierou & Brady 2001, but with the mean mode in it) is
T with the far field cut to pairs closer than ``z_precond`` in z, solved
exactly through an augmented system: the mean-mode field psi_k = sum_j
G_x,j G(z_k - z_j) at the spheres is the zero-mean periodic solution of
psi'' = S / Lz with a jump -G_x,k of psi' at each sphere (S = sum G_x),
written in z order through the mean slopes s_k between neighbours (no row
divides by a gap, so coincident z are harmless); v is eliminated, leaving
four unknowns per sphere (:func:`_assemble_reduced`). In z order every row
couples z-neighbours only: the matrix is banded with a variable width,
apart from the zero-mean and S rows, S's column and the cyclic wrap. So:

- the z order starts after the widest gap between neighbours (the cut),
  and the preconditioner drops the pairs that wrap across it (with the
  bench's random pipes none closer than ``z_precond``); the 1D problem's
  own wrap, the zero-mean and S rows and S's column are kept and stored as
  long rows and columns;
- it is stored as a skyline (the envelope of each row's lower part and each
  column's upper part; :func:`_sky_assemble`) and factorised by LU without
  pivoting inside it (:func:`_sky_lu`): no fill outside the envelope, no
  symbolic analysis, O(N) work and memory. The zero-mean row, the cyclic
  link of psi and the S row come last and pivot on psi_{n-1}, s_0 and S
  (:func:`_sky_row`), so no pivot leans on the lubrication being non-zero;
- where pairs do wrap across the cut (always with the wall, a column of
  touching fixed spheres), a multiplicative Schwarz step after each skyline
  solve solves T exactly on the spheres within ``patch_reach`` of the cut
  (:func:`_cut_patch`).

Should the skyline LU break down (a zero pivot; one sphere) or GMRES not
converge within ``maxiter - FALLBACK_RESERVE`` applications, the previous
path serves: SuperLU (X. S. Li, ACM TOMS 31, 302, 2005) of the whole
augmented system with minimum-degree ordering, refined by GMRES on it. A
solve that meets neither stopping test either way raises
:class:`sim.linalg.HydroError`: every answer returned has its true residual
checked.

The round-off floor. In a resting plug the lubrication entries reach
1/gap_min ~ 1e6 and the rows of L M G cancel from ~1e6 down to O(1), so the
residual of T G = F cannot be computed better than ~eps ||L|| ||v||: on a
plug of 817 resting pairs (N = 480, Lz = 1280, St' = 10) it stagnated at
1.0-1.2e-10 from 25 to 395 applications, with the velocities unchanged to
2.4e-12 between the two. The second test is therefore the normwise backward
error (Rigal & Gaches 1967; the stopping criterion of Arioli, Duff & Ruiz,
SIAM J. Matrix Anal. Appl. 13, 138, 1992)

    eta = ||F - T G|| / (|| |T| |G| || + ||F||),

with |T| |G| the near-field terms of the balance in absolute value
(:func:`_abs_balance`; leaving out the far field's makes eta an
overestimate): G then solves exactly a system whose entries differ from
T's by about eta relatively, as a backward-stable direct solve's would. The
plug's floor is eta = 0.8-1.0e-15; ``btol`` = 1e-14 (:data:`BACKWARD_TOL`).
A dilute system has || |T| |G| || ~ ||F||, so there eta <= 1e-14 is
stricter than ``rtol`` and never decides. ``last["stop"]`` says which test
ended a solve, :attr:`PipeSolver.n_floor` counts the solves the second one
accepted. The rpy level without
fixed spheres needs no solve: v = M F is one pass over the pairs (F = -e_z
has no x component, so the mean mode drops out).

Measured (one thread, CPU time, N = 3840 in 6 x 2 x 10240, the
configuration of ``granviz bench pipe``; medians of 7):

- SuperLU of the whole system (the path before the skyline): 80 ms for the
  solve, 687 k factor entries (~0.1 us each); the skyline LU of the same
  whole system (``z_precond=None``): 9.5 ms for 742 k entries, 2 GMRES
  applications, 16.7 ms for the solve.
- ``z_precond`` 4, 6, 8, 10, 12, 16 a: 9, 6, 4, 4, 3, 2 applications, the
  solve 9.2, 8.6, **8.2**, 9.2, 9.8, 11.4 ms (assembly 1.5-3.2 ms, LU
  1.8-5.6 ms, GMRES 2.6-5.9 ms). Clustered configurations want more of the
  near field: the test's clusters (N = 300) take 201 (no convergence), 10,
  8, 5, 3 applications at 4, 6, 8, 10, 14 a, a 50-sphere plug 13, 10, 8
  at 6, 8, 10 a. 8 a is the default: 4-6 applications over 20 000 steps
  (t = 2000 a/U0) of an N = 300, St' = 10 run as its clusters formed,
  never the fallback.
- Adding the far-field pairs inside each cluster (pairs closer than 2.1 a,
  connected) to the preconditioner: the plug from 10 to 6 applications at
  8 a for 38 % more factor entries, but from 13 to 21 at 6 a; not taken.
- The wall (N = 120-1200 plus Lz / 2 fixed spheres): 9-14 applications
  without the Schwarz step, 5-7 with it (reach 8-24 a alike; 12 a taken);
  at N = 1200 the solve from 24 to 17 ms.
- The skyline LU is backward stable on these systems: ||A x - b|| /
  (||A|| ||x||) ~ 1e-15 for random, wall and clustered (cond 2.4e7) ones.
"""

from __future__ import annotations

import math
import time
from functools import lru_cache

import numpy as np
from numba import njit

from . import ewald
from .cell import minimum_image, minimum_image_array
from .linalg import HydroError
from .lubrication import lub_correction
from .mobility import pair_block
from .resistance import self_image_block

__all__ = ["mean_mode", "PipeTable", "pipe_table", "PipeSolver", "check_pipe_geometry",
           "MAX_CROSS_SECTION", "PIPE_SPACING", "Z_PRECOND", "PATCH_REACH"]

#: widest cross-section side max(Lx, Ly) (units of a) the pipe path accepts:
#: the cut-off grows like max(Lx, Ly) and with it the neighbours per sphere
MAX_CROSS_SECTION = 12.0
#: the table covers |dz| up to this (units of a): R < 1e-15 there in 6 x 2
_TABLE_Z_MAX = 40.0
#: length of the cell the table is computed in: its z-images of R sit at
#: least 80 a away from any tabulated point (R ~ 1e-36 there)
_TABLE_LZ = 2.0 * _TABLE_Z_MAX + 80.0
#: a z coordinate that never wraps: pair_block's minimum image is the identity
_NO_WRAP = 1e300


def mean_mode(dz, box):
    """xx (= yy) pair mobility of the k_perp = 0 modes, closed form (module doc, item 1).

    Parameters
    ----------
    dz : float or array
        Separation along z, units of a (any value; periodic in Lz).
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz); Lz >= 4.

    Returns
    -------
    float or array
        m(dz) in 1/(6 pi mu a): (6 pi / (Lx Ly Lz)) sum_{k_z != 0}
        cos(k_z dz) (sin k_z / k_z)^2 / k_z^2.
    """
    lx, ly, lz = (float(b) for b in box)
    c = 6.0 * math.pi / (lx * ly)
    z = np.abs(np.asarray(dz, dtype=float))
    z = np.abs(minimum_image_array(z, lz))
    h = np.where(z < 2.0, 2.0 / 3.0 + z * z / 2.0 - z ** 3 / 12.0, z)
    return c * (z * z / (2.0 * lz) + 1.0 / (3.0 * lz) + lz / 12.0 - h / 2.0)


def _mean_poly(dz, lx, ly, lz):
    """C [G(dz) + 1/(3 Lz)]: the mean mode without its |dz| < 2 smoothing."""
    z = np.abs(dz)
    return 6.0 * math.pi / (lx * ly) * (z * z / (2.0 * lz) - z / 2.0 + lz / 12.0
                                        + 1.0 / (3.0 * lz))


def check_pipe_geometry(box, z_cut=None):
    """Raise a one-line ValueError when the pipe path cannot serve this cell."""
    lx, ly, lz = (float(b) for b in box)
    if max(lx, ly) > MAX_CROSS_SECTION:
        raise ValueError(
            f"cross-section {lx:g} x {ly:g} is too wide for the pipe path (max side "
            f"{MAX_CROSS_SECTION:g} a: its far field is local in z only over ~max(Lx, Ly)); "
            "use method='dense'")
    if z_cut is not None and lz < 2.0 * z_cut:
        raise ValueError(
            f"Lz = {lz:g} is shorter than twice the pipe path's cut-off {z_cut:.3g} a; "
            "use method='dense'")


#: default table spacing (units of a): 0.05 keeps v_t within 1e-7 of the
#: direct Ewald sum (max abs 2-6e-8 measured at N = 30-300, with and without
#: wall); 0.1 gave up to 9.9e-7
PIPE_SPACING = 0.05


class PipeTable:
    """The local far-field part U(dx, dz) of a narrow cross-section (any Lz).

    Parameters
    ----------
    lx, ly : float
        Cross-section sides, units of a.
    tol : float
        Ewald tolerance of the tabulated values and the level below which
        the remainder R is dropped: z_cut = the smallest |dz| beyond which
        max over dx of |R| (every in-plane component) stays below ``tol``.
    spacing : float
        Target grid spacing (units of a).

    Attributes
    ----------
    table : (nx + 5, nz + 5, 3) float array
        U (xx, xz, zz) at nodes ((i - 2) hx, (k - 2) hz), units of
        1/(6 pi mu a); read by :func:`sim.mobility.pair_block`.
    hx, hz : float
    z_cut : float
        Cut-off along z, units of a.
    self_xx, self_zz : float
        Self mobility minus the mean-mode polynomial at dz = 0.
    build_seconds : float
    """

    def __init__(self, lx, ly, tol=1e-10, spacing=PIPE_SPACING):
        t0 = time.perf_counter()
        self.lx, self.ly, self.tol = float(lx), float(ly), float(tol)
        check_pipe_geometry((self.lx, self.ly, _TABLE_LZ))
        box = (self.lx, self.ly, _TABLE_LZ)
        nx = max(2, int(math.ceil(self.lx / 2.0 / spacing)))
        self.hx = self.lx / 2.0 / nx
        nz = int(math.ceil(_TABLE_Z_MAX / spacing))
        self.hz = _TABLE_Z_MAX / nz
        gx = (np.arange(nx + 5) - 2) * self.hx
        gz = (np.arange(nz + 5) - 2) * self.hz
        dxg, dzg = np.meshgrid(gx, gz, indexing="ij")
        # U is smooth at d = 0 but inf - inf there: such nodes take the value
        # at a point nudged off the singularity (never read for |d| >= 2)
        nudge = np.hypot(dxg, dzg) < 1e-8
        dxe = np.where(nudge, 1e-4, dxg)
        d = np.stack([dxe.ravel(), np.zeros(dxe.size), dzg.ravel()], axis=1)
        rem = ewald.periodic_pair_remainder(d, box, tol=tol)
        # beyond Lx/2 the smooth continuation is the lattice sum minus the
        # far form of the unwrapped separation (the remainder function
        # subtracts that of the minimum image, which kinks at Lx/2)
        out = d[:, 0] > self.lx / 2.0
        if np.any(out):
            do = d[out]
            ro = np.linalg.norm(do, axis=1)
            fa = 0.75 / ro + 0.5 / ro ** 3
            fb = (0.75 / ro - 1.5 / ro ** 3) / ro ** 2
            rem[out] = (ewald.periodic_pair_tensors(do, box, tol=tol) - fa[:, None, None]
                        * np.eye(3) - fb[:, None, None] * do[:, :, None] * do[:, None, :])
        u = np.empty((3, d.shape[0]))
        # the polynomial of the table's own cell, continued as a polynomial
        # in the signed dz so that U stays smooth across dz = 0
        c = 6.0 * math.pi / (self.lx * self.ly)
        dzs = d[:, 2]
        poly = c * (dzs * dzs / (2.0 * _TABLE_LZ) - dzs / 2.0 + _TABLE_LZ / 12.0
                    + 1.0 / (3.0 * _TABLE_LZ))
        u[0] = rem[:, 0, 0] - poly
        u[1] = rem[:, 0, 2]
        u[2] = rem[:, 2, 2]
        full = u.reshape(3, nx + 5, nz + 5).transpose(1, 2, 0)
        # R = RPY_free + U - C q at nodes with dz >= 2 (free far form there)
        r = np.maximum(np.hypot(dxg, dzg), 1.0)  # only nodes with dz >= 2 are used
        a_ = 0.75 / r + 0.5 / r ** 3
        b_ = 0.75 / r - 1.5 / r ** 3
        nxv, nzv = dxg / r, dzg / r
        rr = np.stack([a_ + b_ * nxv * nxv + full[:, :, 0], b_ * nxv * nzv + full[:, :, 1],
                       a_ + b_ * nzv * nzv + full[:, :, 2]], axis=-1)
        cols = (gz >= 2.0)
        inside = (gx >= 0.0) & (gx <= self.lx / 2.0 + 1e-12)
        worst = np.max(np.abs(rr[inside][:, cols]), axis=(0, 2))
        # tail maximum: the largest |R| at this dz or beyond
        tail = np.maximum.accumulate(worst[::-1])[::-1]
        ok = np.flatnonzero(tail <= self.tol)
        if ok.size == 0:
            raise ValueError(f"tol = {tol:g} is below what the pipe table reaches within "
                             f"|dz| <= {_TABLE_Z_MAX:g}; use method='dense'")
        self.z_cut = float(gz[cols][ok[0]])
        self.max_remainder_at_cut = float(worst[ok[0]])
        keep = int(math.ceil(self.z_cut / self.hz)) + 5
        self.table = np.ascontiguousarray(full[:, :keep])
        s = ewald.periodic_self_tensor(box, tol=tol)
        self.self_xx = float(s[0, 0]) - float(_mean_poly(0.0, self.lx, self.ly, _TABLE_LZ))
        self.self_zz = float(s[2, 2])
        self.build_seconds = time.perf_counter() - t0


@lru_cache(maxsize=16)
def pipe_table(lx, ly, tol=1e-10, spacing=PIPE_SPACING):
    """The :class:`PipeTable` of a cross-section, built once per process."""
    return PipeTable(lx, ly, tol=tol, spacing=spacing)


# --------------------------------------------------------------------------
# z-sorted neighbours (njit)
# --------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _count_window(z, lz, cut):
    """Number of pairs (i < j cyclically) of z-sorted centres closer than cut along z."""
    n = z.shape[0]
    cnt = 0
    for i in range(n):
        for s in range(1, n):
            j = i + s
            dz = 0.0
            if j < n:
                dz = z[j] - z[i]
            else:
                j -= n
                dz = z[j] + lz - z[i]
            if dz >= cut:
                break
            cnt += 1
    return cnt


@njit(cache=True, nogil=True)
def _fill_window(z, lz, cut, pi, pj):
    """Fill pi, pj with the pairs :func:`_count_window` counts (Lz >= 2 cut: each once)."""
    n = z.shape[0]
    q = 0
    for i in range(n):
        for s in range(1, n):
            j = i + s
            dz = 0.0
            if j < n:
                dz = z[j] - z[i]
            else:
                j -= n
                dz = z[j] + lz - z[i]
            if dz >= cut:
                break
            pi[q] = i
            pj[q] = j
            q += 1
    return q


@njit(cache=True, nogil=True)
def _pair_mobility(x, z, pi, pj, table, hx, hz, lx, lz, out, want_xx=True):
    """RPY_free + U of every pair (npair, 3) = (xx, xz, zz): the local far field.

    Table interpolation as :func:`sim.mobility.pair_block` (bicubic
    Lagrange; overlap form of RPY for r < 2), with dz the minimum image;
    ``want_xx`` False leaves xx at 0 (settling without fixed spheres).
    """
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        dz = minimum_image(z[i] - z[j], lz)
        mxx, mxz, mzz = pair_block(x[i] - x[j], dz, table, hx, hz, lx, _NO_WRAP, want_xx)
        out[q, 0] = mxx
        out[q, 1] = mxz
        out[q, 2] = mzz
    return out


@njit(cache=True, nogil=True)
def _pair_lubrication(x, z, pi, pj, lx, ly, lz, r_lub, gap_min, out):
    """Lubrication corrections of every pair, summed over its x- and y-images.

    Brady & Bossis (1988): R2B_exact - R2B_inf (Jeffrey & Onishi 1984,
    :func:`sim.lubrication.lub_correction`), in-plane blocks as in
    :func:`sim.resistance.add_lubrication`. out (npair, 6): the (11) block
    (xx, xz, zz), added on (i, i) and (j, j), and the (12) block, on (i, j)
    and (j, i). Needs Lz > 2 r_lub (one z-image within reach). Returns the
    number of pair images that contributed.
    """
    ky = int(math.floor(r_lub / ly))
    kx = int(math.floor(r_lub / lx)) + 1
    rl2 = r_lub * r_lub
    count = 0
    for q in range(pi.shape[0]):
        for c in range(6):
            out[q, c] = 0.0
        i = pi[q]
        j = pj[q]
        dz = minimum_image(z[i] - z[j], lz)
        if abs(dz) >= r_lub:
            continue
        mx = minimum_image(x[i] - x[j], lx)
        for sx in range(-kx, kx + 1):
            dx = mx + sx * lx
            if abs(dx) >= r_lub:
                continue
            for k in range(-ky, ky + 1):
                dy = k * ly
                r2 = dx * dx + dy * dy + dz * dz
                if r2 >= rl2:
                    continue
                s = math.sqrt(r2)
                d11x, d12x, d11y, d12y = lub_correction(s, gap_min)
                nx = dx / s
                nz = dz / s
                pxx = nx * nx
                pxz = nx * nz
                pzz = nz * nz
                out[q, 0] += d11y + (d11x - d11y) * pxx
                out[q, 1] += (d11x - d11y) * pxz
                out[q, 2] += d11y + (d11x - d11y) * pzz
                out[q, 3] += d12y + (d12x - d12y) * pxx
                out[q, 4] += (d12x - d12y) * pxz
                out[q, 5] += d12y + (d12x - d12y) * pzz
                count += 1
    return count


@njit(cache=True, nogil=True)
def _precondition_pairs(z, pi, pj, lub, z_precond, sd):
    """Pairs of the skyline preconditioner: (near, lubp, lq).

    near (npair,) bool: far-field pairs closer than ``z_precond`` in z;
    lubp (npair,) bool: pairs with lubrication; both without the pairs that
    wrap across the start of the z order (pj < pi, :func:`_fill_window`);
    lq: indices of every pair with lubrication (for the exact operator).
    """
    npair = pi.shape[0]
    near = np.empty(npair, np.bool_)
    lubp = np.zeros(npair, np.bool_)
    cnt = 0
    for p in range(npair):
        inner = pj[p] > pi[p]
        near[p] = inner and z[pj[p]] - z[pi[p]] < z_precond
        if sd and not (lub[p, 0] == 0.0 and lub[p, 2] == 0.0 and lub[p, 3] == 0.0
                       and lub[p, 5] == 0.0):
            lubp[p] = inner
            cnt += 1
    lq = np.empty(cnt, np.int64)
    cnt = 0
    for p in range(npair):
        if sd and not (lub[p, 0] == 0.0 and lub[p, 2] == 0.0 and lub[p, 3] == 0.0
                       and lub[p, 5] == 0.0):
            lq[cnt] = p
            cnt += 1
    return near, lubp, lq


@njit(cache=True, nogil=True)
def _settle_rpy(pi, pj, mob, szz, n, out):
    """v = M F for F = -e_z on every sphere (N, 2): the mean mode needs F_x, so drops out."""
    for i in range(n):
        out[i, 0] = 0.0
        out[i, 1] = -szz
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        out[i, 0] -= mob[q, 1]
        out[i, 1] -= mob[q, 2]
        out[j, 0] -= mob[q, 1]
        out[j, 1] -= mob[q, 2]
    return out


def _gmres(matvec, psolve, b, x, rtol, maxiter, restart=30):
    """Right-preconditioned restarted GMRES (Saad & Schultz 1986) from x.

    Returns (x, relative residual ||b - A x|| / ||b|| of the true residual,
    preconditioner applications).
    """
    nb = float(np.linalg.norm(b))
    if nb == 0.0:
        return np.zeros_like(b), 0.0, 0
    r = b - matvec(x)
    res = float(np.linalg.norm(r)) / nb
    its = 0
    while res > rtol and its < maxiter:
        m = min(restart, maxiter - its)
        beta = float(np.linalg.norm(r))
        v = np.zeros((m + 1, b.size))
        z = np.zeros((m, b.size))
        h = np.zeros((m + 1, m))
        v[0] = r / beta
        g = np.zeros(m + 1)
        g[0] = beta
        cs = np.zeros(m)
        sn = np.zeros(m)
        k_used = 0
        for k in range(m):
            z[k] = psolve(v[k])
            its += 1
            w = matvec(z[k])
            for i in range(k + 1):
                h[i, k] = np.dot(w, v[i])
                w -= h[i, k] * v[i]
            h[k + 1, k] = np.linalg.norm(w)
            if h[k + 1, k] > 0.0:
                v[k + 1] = w / h[k + 1, k]
            for i in range(k):
                tmp = cs[i] * h[i, k] + sn[i] * h[i + 1, k]
                h[i + 1, k] = -sn[i] * h[i, k] + cs[i] * h[i + 1, k]
                h[i, k] = tmp
            den = math.hypot(h[k, k], h[k + 1, k])
            cs[k], sn[k] = (1.0, 0.0) if den == 0.0 else (h[k, k] / den, h[k + 1, k] / den)
            h[k, k] = cs[k] * h[k, k] + sn[k] * h[k + 1, k]
            h[k + 1, k] = 0.0
            g[k + 1] = -sn[k] * g[k]
            g[k] = cs[k] * g[k]
            k_used = k + 1
            if abs(g[k + 1]) / nb <= 0.1 * rtol or h[k + 1, k] == 0.0:
                break
        y = np.linalg.solve(np.triu(h[:k_used, :k_used]), g[:k_used]) if k_used else []
        for i in range(k_used):
            x = x + y[i] * z[i]
        r = b - matvec(x)
        res = float(np.linalg.norm(r)) / nb
    return x, res, its


#: SuperLU settings of the factorisation (scipy.sparse.linalg.splu): minimum
#: degree on A + A^T, a diagonal pivot unless it is below 1e-4 of its column
#: (measured fastest; the reasons are in the README, "Long pipes")
LU_OPTIONS = {"permc_spec": "MMD_AT_PLUS_A", "diag_pivot_thresh": 1e-4,
              "options": {"SymmetricMode": True}}
#: the fallback: column minimum degree with partial pivoting (slower, more fill)
LU_PIVOTED = {"permc_spec": "COLAMD", "diag_pivot_thresh": 1.0}
#: far-field pairs closer than this in z (units of a) enter the skyline
#: preconditioner (measured in the module doc)
Z_PRECOND = 8.0
#: spheres within this distance (a) of the cut form the patch of the
#: Schwarz step when pairs wrap across it (measured in the module doc)
PATCH_REACH = 12.0
#: preconditioner applications kept back from the skyline GMRES for the
#: sparse-LU fallback (which needs 1-3)
FALLBACK_RESERVE = 5
#: the solve also stops when its normwise backward error
#: ||F - T G|| / (|| |T| |G| || + ||F||) is below this (module doc, "The
#: round-off floor"): 10 times the floor measured in plugs
BACKWARD_TOL = 1e-14


class PipeSolver:
    """Terminal velocities of a monolayer in a long narrow pipe (the pipe path).

    Parameters
    ----------
    box : tuple of 3 float
        Cell sides; max(Lx, Ly) <= MAX_CROSS_SECTION and Lz >= 2 z_cut.
    hydro : {"rpy", "sd"}
    n_mobile : int
        The first ``n_mobile`` spheres passed to :meth:`terminal_velocities`
        are mobile, the rest fixed (velocity 0, force unknown).
    tol, spacing : float
        Ewald tolerance (and remainder cut-off level) and spacing of the
        :class:`PipeTable`.
    r_lub, gap_min : float
        Lubrication cut-off and gap floor (as :class:`sim.SimParams`).
    rtol : float
        Stop when the relative residual ||F - T G|| / ||F|| of the force
        balance (:func:`_apply_op`) is at most this.
    btol : float
        Or when its backward error ||F - T G|| / (|| |T| |G| || + ||F||) is
        at most this (the round-off floor of stiff plugs; module doc).
    maxiter : int
        Preconditioner applications allowed before :class:`HydroError`
        (FALLBACK_RESERVE of them are kept for the sparse-LU fallback).
    z_precond : float or None
        Far-field pairs with |dz| below this (units of a) enter the skyline
        preconditioner; None: every pair within z_cut.
    patch_reach : float
        Reach (a) of the Schwarz patch at the cut; 0 turns it off.

    Attributes
    ----------
    timings : dict
        Accumulated wall seconds in "mobility", "lubrication", "solve".
    solve_parts : dict
        The "solve" seconds split into "assemble" (the skyline system),
        "factor" (its LU), "iterate" (GMRES) and "fallback" (sparse LU).
    last : dict
        Of the last solve: "iterations" (preconditioner applications),
        "residual" (relative), "backward_error", "stop" ("residual" or
        "backward error": the test that ended it), "n_pairs" (far-field
        pairs within z_cut),
        "n_lub_pairs" (pair images in the lubrication), "lu" (what served:
        "skyline", or "fast" / "pivoted" for the sparse-LU fallback),
        "n_factor" (entries of the skyline factors), "n_wrap_pairs" (pairs
        across the cut), "n_patch" (spheres in the Schwarz patch).
    n_floor : int
        Solves accepted by the backward-error test with the relative
        residual above ``rtol``.
    """

    def __init__(self, box, hydro, n_mobile, *, tol=1e-10, spacing=PIPE_SPACING, r_lub=4.0,
                 gap_min=1e-6, rtol=1e-10, btol=BACKWARD_TOL, maxiter=200,
                 z_precond=Z_PRECOND, patch_reach=PATCH_REACH):
        self.box = tuple(float(b) for b in box)
        if hydro not in ("rpy", "sd"):
            raise ValueError(f"the pipe path serves hydro 'rpy' and 'sd', got {hydro!r}")
        self.hydro = hydro
        self.n_mobile = int(n_mobile)
        lx, ly, lz = self.box
        check_pipe_geometry(self.box)
        self.table = pipe_table(lx, ly, float(tol), float(spacing))
        self.r_lub = float(r_lub)
        self.gap_min = float(gap_min)
        check_pipe_geometry(self.box, max(self.table.z_cut, self.r_lub if hydro == "sd" else 0.0))
        self.rtol = float(rtol)
        self.btol = float(btol)
        self.maxiter = int(maxiter)
        self.n_floor = 0
        self.z_precond = None if z_precond is None else float(z_precond)
        self.lub_self = np.array(self_image_block(lx, ly, lz, self.r_lub)[:3]) if hydro == "sd" \
            else np.zeros(3)
        self.timings = {"mobility": 0.0, "lubrication": 0.0, "solve": 0.0}
        self.solve_parts = {"assemble": 0.0, "factor": 0.0, "iterate": 0.0, "fallback": 0.0}
        self.last = {"iterations": 0, "residual": 0.0, "backward_error": 0.0,
                     "stop": "residual", "n_pairs": 0, "n_lub_pairs": 0}
        self.lu_options = dict(LU_OPTIONS)
        self.restart = 30
        self.patch_reach = float(patch_reach)

    def _sorted(self, xz_all):
        lx, _, lz = self.box
        x = np.mod(xz_all[:, 0], lx)
        z = np.mod(xz_all[:, 1], lz)
        z[z >= lz] -= lz
        order = np.argsort(z, kind="stable")
        zs = z[order]
        if len(zs) > 1:
            # start the z order after the widest gap (the preconditioner's
            # cut, module doc); z stays increasing, over less than Lz
            gaps = np.diff(zs, append=zs[0] + lz)
            c = (int(np.argmax(gaps)) + 1) % len(zs)
            order = np.roll(order, -c)
            zs = np.concatenate([zs[c:], zs[:c] + lz])
        return order, np.ascontiguousarray(x[order]), np.ascontiguousarray(zs)

    def pairs(self, xz_all, want_xx=True):
        """(order, x, z, pi, pj, mob): z-sorted centres, pairs within z_cut, their M blocks.

        ``want_xx`` False skips the xx blocks (left 0): settling needs only
        xz and zz when no sphere is fixed.
        """
        order, x, z = self._sorted(np.asarray(xz_all, dtype=float))
        t = self.table
        cut = t.z_cut
        npair = _count_window(z, self.box[2], cut)
        pi = np.empty(npair, np.int64)
        pj = np.empty(npair, np.int64)
        _fill_window(z, self.box[2], cut, pi, pj)
        mob = np.empty((npair, 3))
        _pair_mobility(x, z, pi, pj, t.table, t.hx, t.hz, self.box[0], self.box[2], mob, want_xx)
        return order, x, z, pi, pj, mob

    def mobility_matrix(self, xz_all):
        """Dense (2n, 2n) in-plane mobility [x0, z0, x1, ...] as the pipe path sees it.

        For tests and small n: the local pairs plus the mean-mode polynomial
        between every pair (input order).
        """
        xz_all = np.asarray(xz_all, dtype=float)
        n = len(xz_all)
        lx, ly, lz = self.box
        order, x, z, pi, pj, mob = self.pairs(xz_all)
        m = np.zeros((2 * n, 2 * n))
        dz = z[:, None] - z[None, :]
        m[0::2, 0::2] = _mean_poly(dz, lx, ly, lz)
        idx = np.arange(n)
        m[2 * idx, 2 * idx] += self.table.self_xx
        m[2 * idx + 1, 2 * idx + 1] += self.table.self_zz
        for q in range(len(pi)):
            i, j = pi[q], pj[q]
            blk = np.array([[mob[q, 0], mob[q, 1]], [mob[q, 1], mob[q, 2]]])
            m[2 * i:2 * i + 2, 2 * j:2 * j + 2] += blk
            m[2 * j:2 * j + 2, 2 * i:2 * i + 2] += blk
        inv = np.empty(n, int)
        inv[order] = idx
        p = np.ravel(np.column_stack([2 * inv, 2 * inv + 1]))
        return m[np.ix_(p, p)]

    def terminal_velocities(self, xz_all):
        """(n_mobile, 2) terminal velocities (vx, vz) under F = -e_z, units of U0.

        Parameters
        ----------
        xz_all : (n, 2) float array
            In-plane centres, mobile spheres first, then fixed ones.

        Raises
        ------
        sim.linalg.HydroError
            Neither the skyline-preconditioned GMRES nor the sparse-LU
            fallback meets ``rtol`` or ``btol`` within ``maxiter``
            preconditioner applications (or the system is singular).
        """
        xz_all = np.asarray(xz_all, dtype=float)
        n = len(xz_all)
        nm = self.n_mobile
        lx, ly, lz = self.box
        tm = self.timings
        t0 = time.perf_counter()
        order, x, z, pi, pj, mob = self.pairs(xz_all, want_xx=not (self.hydro == "rpy" and n == nm))
        t1 = time.perf_counter()
        tm["mobility"] += t1 - t0
        self.last = {"iterations": 0, "residual": 0.0, "backward_error": 0.0,
                     "stop": "residual", "n_pairs": len(pi), "n_lub_pairs": 0,
                     "lu": None, "n_factor": 0, "n_wrap_pairs": 0, "n_patch": 0}
        if self.hydro == "rpy" and n == nm:
            out = np.empty((n, 2))
            _settle_rpy(pi, pj, mob, self.table.self_zz, n, out)
            v = np.empty((n, 2))
            v[order] = out
            tm["mobility"] += time.perf_counter() - t1
            return v
        sd = self.hydro == "sd"
        lub = np.zeros((len(pi), 6))
        if sd:
            self.last["n_lub_pairs"] = _pair_lubrication(x, z, pi, pj, lx, ly, lz, self.r_lub,
                                                         self.gap_min, lub)
        t2 = time.perf_counter()
        tm["lubrication"] += t2 - t1
        fixed = order >= nm
        b = np.zeros(2 * n)
        b[2 * np.flatnonzero(~fixed) + 1] = -1.0
        g2, res, eta, its = self._solve_skyline(z, fixed, pi, pj, mob, lub, sd, b)
        self.last["lu"] = "skyline"
        err = None
        if not self._converged(res, eta) and its < self.maxiter:
            t3 = time.perf_counter()
            g2b, resb, etab, itsb, kind, err = self._solve_sparse_lu(z, fixed, pi, pj, mob, lub,
                                                                     sd, self.maxiter - its)
            its += itsb
            if self._converged(resb, etab) or (resb < res and not self._converged(res, eta)):
                g2, res, eta = g2b, resb, etab
                self.last["lu"] = kind
            self.solve_parts["fallback"] += time.perf_counter() - t3
        self.last["iterations"] = its
        self.last["residual"] = res
        self.last["backward_error"] = eta
        self.last["stop"] = "residual" if res <= self.rtol else "backward error"
        tm["solve"] += time.perf_counter() - t2
        if not self._converged(res, eta):
            if err is not None and not math.isfinite(res):
                raise HydroError(f"the pipe-path system is singular ({err}); the configuration "
                                 "may overlap or be singular")
            raise HydroError(f"the pipe-path solve did not converge: relative residual {res:.2e} "
                             f"(tolerance {self.rtol:g}), backward error {eta:.2e} (tolerance "
                             f"{self.btol:g}) after {its} iterations")
        if res > self.rtol:
            self.n_floor += 1
        tab = self.table
        vs = _far_velocities(g2, z, lz, 6.0 * math.pi / (lx * ly), tab.self_xx, tab.self_zz, pi,
                             pj, mob, np.empty(n), np.empty((n, 2)))
        v = np.empty((n, 2))
        v[order] = vs
        return np.ascontiguousarray(v[:nm])

    def _converged(self, res, eta):
        """Either stopping test met: relative residual <= rtol, or backward error <= btol."""
        return res <= self.rtol or eta <= self.btol

    def _solve_skyline(self, z, fixed, pi, pj, mob, lub, sd, b):
        """GMRES on T G = F with the skyline preconditioner.

        Returns (G (2n,), relative residual, backward error, applications).

        The preconditioner is the augmented system (:func:`_sky_assemble`) of
        the far-field pairs closer than ``z_precond`` in z and of every
        lubrication pair, less the pairs that cross the cut at the start of
        the z order (the widest gap); a breakdown of its LU gives an
        infinite residual and no applications.
        """
        lx, ly, lz = self.box
        tab = self.table
        sp_ = self.solve_parts
        if len(z) < 2:
            return np.zeros_like(b), math.inf, math.inf, 0  # the skyline order needs two
        t0 = time.perf_counter()
        cm = 6.0 * math.pi / (lx * ly)
        zp = tab.z_cut if self.z_precond is None else self.z_precond
        near, lubp, lq = _precondition_pairs(z, pi, pj, lub, zp, sd)
        f, lptr, g, uptr, val = _sky_assemble(z, lz, cm, fixed, pi, pj, mob, near, lub, lubp,
                                              tab.self_xx, tab.self_zz, self.lub_self, sd)
        t1 = time.perf_counter()
        sp_["assemble"] += t1 - t0
        bad = _sky_lu(f, lptr, g, uptr, val)
        t2 = time.perf_counter()
        sp_["factor"] += t2 - t1
        self.last["n_factor"] = int(val.size)
        self.last["n_wrap_pairs"] = int(np.count_nonzero(pj < pi))
        if bad >= 0:
            return np.zeros_like(b), math.inf, math.inf, 0
        wrap = pj < pi
        if self.patch_reach > 0.0 and (np.any(z[pj[wrap]] + lz - z[pi[wrap]] < zp)
                                       or np.any(pj[lq] < pi[lq])):
            patch = _cut_patch(z, lz, cm, fixed, pi, pj, mob, lq, lub, self.lub_self,
                               tab.self_xx, tab.self_zz, sd, self.patch_reach)
        else:
            e = np.zeros(0, np.int64)
            patch = (e, np.zeros((0, 0)), e, e, e)
        self.last["n_patch"] = len(patch[0]) // 2
        n = len(z)
        x0 = _sky_precondition(b, n, f, lptr, g, uptr, val, np.empty(4 * n + 1), np.empty_like(b))
        if len(patch[0]):
            _patch_correct(x0, b, z, lz, cm, tab.self_xx, tab.self_zz, pi, pj, mob, lub,
                           self.lub_self, fixed, sd, *patch, np.empty(n), np.empty(n),
                           np.empty((n, 2)), np.empty(len(patch[0])))
        if not np.all(np.isfinite(x0)):
            return np.zeros_like(b), math.inf, math.inf, 1
        budget = max(1, self.maxiter - FALLBACK_RESERVE)
        xs, res, eta, k = _gmres_sky(b, x0, self.rtol, self.btol, budget - 1, self.restart, z,
                                     lz, cm,
                                tab.self_xx, tab.self_zz, pi, pj, mob, lq, lub, self.lub_self,
                                fixed, sd, f, lptr, g, uptr, val, *patch)
        sp_["iterate"] += time.perf_counter() - t2
        return xs, res, eta, k + 1

    def _solve_sparse_lu(self, z, fixed, pi, pj, mob, lub, sd, maxiter):
        """The fallback: SuperLU of the whole augmented system, refined by GMRES on it.

        Returns (G (2n,), relative residual and backward error of T G = F,
        applications, kind, error).
        """
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        lx, ly, lz = self.box
        n = len(z)
        size = 4 * n + 1
        cm = 6.0 * math.pi / (lx * ly)
        tab = self.table
        args = (tab.self_xx, tab.self_zz, lub, self.lub_self, sd)
        ip, ix, dv = _assemble_reduced(z, lz, cm, fixed, pi, pj, mob, np.ones(len(pi), np.bool_),
                                       *args)
        a = sp.csr_matrix((dv, ix, ip), shape=(size, size)).tocsc()
        b = np.zeros(size)
        b[4 * np.flatnonzero(~fixed) + 1] = -1.0
        its = 0
        res = math.inf
        best = None
        kind = None
        err = None
        # the fast factorisation pivots only on tiny diagonals; should it
        # fail or leave GMRES short, the partially pivoted one is tried
        for name, opts in (("fast", self.lu_options), ("pivoted", LU_PIVOTED)):
            if its >= maxiter:
                break
            try:
                lu = splu(a, **opts)
            except RuntimeError as exc:
                err = exc
                continue
            with np.errstate(all="ignore"):
                xs = lu.solve(b)
                if not np.all(np.isfinite(xs)):
                    xs = np.zeros(size)
                xs, r, k = _gmres(a.dot, lu.solve, b, xs, self.rtol, maxiter - its - 1)
            its += k + 1
            if r < res:  # a fallback without iterations left must not undo progress
                best, res, kind = xs, r, name
            if res <= self.rtol:
                break
        if best is None:
            return np.zeros(2 * n), math.inf, math.inf, its, kind, err
        g2 = np.ascontiguousarray(np.column_stack([best[0:4 * n:4], best[1:4 * n:4]]).ravel())
        # the residual of the force balance itself, as the skyline path reports it
        lq = _precondition_pairs(z, pi, pj, lub, 0.0, sd)[2]
        vf = np.empty((n, 2))
        t = _apply_op(g2, z, lz, cm, tab.self_xx, tab.self_zz, pi, pj, mob, lq, lub,
                      self.lub_self, fixed, sd, np.empty(n), vf, np.empty(2 * n))
        sc = _abs_balance(g2, vf, pi, pj, lq, lub, self.lub_self, fixed, sd, np.empty(2 * n))
        bf = np.zeros(2 * n)
        bf[2 * np.flatnonzero(~fixed) + 1] = -1.0
        nb = float(np.linalg.norm(bf))
        nr = float(np.linalg.norm(bf - t))
        rf = nr / nb if nb > 0.0 else 0.0
        eta = nr / (float(np.linalg.norm(sc)) + nb) if nb > 0.0 else 0.0
        return g2, max(res, rf), eta, its, kind, err


# --------------------------------------------------------------------------
# the system with the velocities eliminated (4 unknowns per sphere)
# --------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _adjacency(n, pi, pj, keep):
    """CSR lists of each sphere's partners over the pairs with keep[p]: (ptr, nb, pair)."""
    deg = np.zeros(n + 1, np.int64)
    for p in range(pi.shape[0]):
        if keep[p]:
            deg[pi[p] + 1] += 1
            deg[pj[p] + 1] += 1
    for k in range(n):
        deg[k + 1] += deg[k]
    nb = np.empty(deg[n], np.int64)
    pr = np.empty(deg[n], np.int64)
    fill = deg[:n].copy()
    for p in range(pi.shape[0]):
        if keep[p]:
            a = pi[p]
            b = pj[p]
            nb[fill[a]] = b
            pr[fill[a]] = p
            fill[a] += 1
            nb[fill[b]] = a
            pr[fill[b]] = p
            fill[b] += 1
    return deg, nb, pr


@njit(cache=True, nogil=True)
def _w_row(j, comp, mptr, mnb, mpr, mob, sxx, szz, cm, lz, n, scale, acc, mark, used, nu):
    """Add scale * (row comp of v_j = W x) into the accumulator; returns the new count."""
    # self block
    c = 4 * j + comp
    w = sxx if comp == 0 else szz
    if mark[c] == 0:
        mark[c] = 1
        used[nu] = c
        nu += 1
    acc[c] += scale * w
    for e in range(mptr[j], mptr[j + 1]):
        ll = mnb[e]
        p = mpr[e]
        cx = 4 * ll
        if comp == 0:
            wx = mob[p, 0]
            wz = mob[p, 1]
        else:
            wx = mob[p, 1]
            wz = mob[p, 2]
        if mark[cx] == 0:
            mark[cx] = 1
            used[nu] = cx
            nu += 1
        acc[cx] += scale * wx
        if mark[cx + 1] == 0:
            mark[cx + 1] = 1
            used[nu] = cx + 1
            nu += 1
        acc[cx + 1] += scale * wz
    if comp == 0:
        c = 4 * j + 2
        if mark[c] == 0:
            mark[c] = 1
            used[nu] = c
            nu += 1
        acc[c] += scale * cm
        c = 4 * n
        if mark[c] == 0:
            mark[c] = 1
            used[nu] = c
            nu += 1
        acc[c] += scale * cm / (3.0 * lz)
    return nu


@njit(cache=True, nogil=True)
def _assemble_reduced(z, lz, cm, fixed, pi, pj, mob, use_mob, sxx, szz, lub, lub_self, sd):
    """CSR (indptr, indices, data) of the augmented system with v eliminated.

    Unknowns per z-sorted sphere k: [G_x, G_z, psi, s] at 4 k, then S at
    4 n. The far-field rows v = W x (v_j = sum_l M_jl G_l + C (psi_j + S /
    (3 Lz)) e_x, M_jl the local blocks ``mob`` and the self blocks) turn the
    force balance of a mobile sphere, G_k + sum_j L_kj v_j = F_k, into the
    row e_k + sum_j L_kj W_j (a sparse product, formed row by row with a
    dense accumulator: Gustavson, ACM TOMS 4, 250, 1978), and a fixed
    sphere's v_k = 0 into W_k x = 0. The mean mode psi_k = sum_j G_x,j
    G(z_k - z_j) enters through its defining 1D problem, with h_k = z_{k+1}
    - z_k (cyclic), s_k the mean slope on (z_k, z_{k+1}) and kappa = S / Lz
    its curvature: psi_{k+1} - psi_k - h_k s_k = 0 and s_k - s_{k-1} + G_x,k
    - kappa (h_k + h_{k-1}) / 2 = 0 (the jump of G' at a sphere), the second
    for k = 0 replaced by the zero mean sum_k [h_k (psi_k + psi_{k+1}) / 2 -
    kappa h_k^3 / 12] = 0; and S - sum G_x = 0. No row divides by a gap h,
    so coincident z are harmless. ``use_mob`` (npair,) bool selects the
    far-field pairs that enter W.
    """
    n = z.shape[0]
    size = 4 * n + 1
    mptr, mnb, mpr = _adjacency(n, pi, pj, use_mob)
    haslub = np.zeros(pi.shape[0], np.bool_)
    if sd:
        for p in range(pi.shape[0]):
            haslub[p] = not (lub[p, 0] == 0.0 and lub[p, 2] == 0.0 and lub[p, 3] == 0.0
                             and lub[p, 5] == 0.0)
    lptr, lnb, lpr = _adjacency(n, pi, pj, haslub)
    # capacity: per force row, (1 + lub partners) W rows of (2 (deg + 1) + 2)
    cap = 8 * n + 16
    for k in range(n):
        for jj in range(-1, lptr[k + 1] - lptr[k]):
            j = k if jj < 0 else lnb[lptr[k] + jj]
            cap += 2 * (2 * (2 * (mptr[j + 1] - mptr[j] + 1) + 2))
    indptr = np.zeros(size + 1, np.int64)
    indices = np.empty(cap, np.int64)
    data = np.empty(cap)
    acc = np.zeros(size)
    mark = np.zeros(size, np.int8)
    used = np.empty(size, np.int64)
    q = 0
    gs = 4 * n
    for r in range(size):
        nu = 0
        k = r // 4
        a = r % 4
        if r == gs:
            for m in range(n):
                c = 4 * m
                mark[c] = 1
                used[nu] = c
                nu += 1
                acc[c] = -1.0
            mark[gs] = 1
            used[nu] = gs
            nu += 1
            acc[gs] = 1.0
        elif a < 2:
            if fixed[k]:
                nu = _w_row(k, a, mptr, mnb, mpr, mob, sxx, szz, cm, lz, n, 1.0, acc, mark,
                            used, nu)
            else:
                c = 4 * k + a
                mark[c] = 1
                used[nu] = c
                nu += 1
                acc[c] += 1.0
                if sd:
                    # diagonal lubrication block: self images plus every (11) part
                    bxx = lub_self[0]
                    bxz = lub_self[1]
                    bzz = lub_self[2]
                    for e in range(lptr[k], lptr[k + 1]):
                        p = lpr[e]
                        bxx += lub[p, 0]
                        bxz += lub[p, 1]
                        bzz += lub[p, 2]
                    w0 = bxx if a == 0 else bxz
                    w1 = bxz if a == 0 else bzz
                    nu = _w_row(k, 0, mptr, mnb, mpr, mob, sxx, szz, cm, lz, n, w0, acc, mark,
                                used, nu)
                    nu = _w_row(k, 1, mptr, mnb, mpr, mob, sxx, szz, cm, lz, n, w1, acc, mark,
                                used, nu)
                    for e in range(lptr[k], lptr[k + 1]):
                        j = lnb[e]
                        if fixed[j]:
                            continue  # v_j = 0
                        p = lpr[e]
                        w0 = lub[p, 3] if a == 0 else lub[p, 4]
                        w1 = lub[p, 4] if a == 0 else lub[p, 5]
                        nu = _w_row(j, 0, mptr, mnb, mpr, mob, sxx, szz, cm, lz, n, w0, acc,
                                    mark, used, nu)
                        nu = _w_row(j, 1, mptr, mnb, mpr, mob, sxx, szz, cm, lz, n, w1, acc,
                                    mark, used, nu)
        else:
            kn = k + 1 if k + 1 < n else 0
            kp = k - 1 if k > 0 else n - 1
            if a == 2:
                # psi_{k+1} - psi_k - h_k s_k = 0
                hk = z[kn] - z[k] if k + 1 < n else z[0] + lz - z[k]
                for c, w in ((4 * kn + 2, 1.0), (4 * k + 2, -1.0), (4 * k + 3, -hk)):
                    if mark[c] == 0:
                        mark[c] = 1
                        used[nu] = c
                        nu += 1
                    acc[c] += w
            elif k > 0:
                # s_k - s_{k-1} + G_x,k - kappa (h_k + h_{k-1}) / 2 = 0
                hk = z[kn] - z[k] if k + 1 < n else z[0] + lz - z[k]
                hp = z[k] - z[kp]
                for c, w in ((4 * k + 3, 1.0), (4 * kp + 3, -1.0), (4 * k, 1.0),
                             (gs, -(hk + hp) / (2.0 * lz))):
                    if mark[c] == 0:
                        mark[c] = 1
                        used[nu] = c
                        nu += 1
                    acc[c] += w
            else:
                # zero mean: sum_m [h_m (psi_m + psi_{m+1}) / 2 - kappa h_m^3 / 12] = 0
                for m in range(n):
                    mn = m + 1 if m + 1 < n else 0
                    mp = m - 1 if m > 0 else n - 1
                    hm = z[mn] - z[m] if m + 1 < n else z[0] + lz - z[m]
                    hq = z[m] - z[mp] if m > 0 else z[m] + lz - z[n - 1]
                    c = 4 * m + 2
                    if mark[c] == 0:
                        mark[c] = 1
                        used[nu] = c
                        nu += 1
                    acc[c] += 0.5 * (hm + hq)
                    if mark[gs] == 0:
                        mark[gs] = 1
                        used[nu] = gs
                        nu += 1
                    acc[gs] += -hm * hm * hm / (12.0 * lz)
        for u in range(nu):
            c = used[u]
            indices[q] = c
            data[q] = acc[c]
            q += 1
            acc[c] = 0.0
            mark[c] = 0
        indptr[r + 1] = q
    return indptr, indices[:q], data[:q]


# --------------------------------------------------------------------------
# the exact operator without a matrix, and the skyline preconditioner
# --------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _mean_field(z, lz, g, psi):
    """psi_k = sum_j g_j G(z_k - z_j) at the z-sorted centres in O(N) (module doc, item 1).

    The 1D problem of the Green's function G, solved by running sums in z
    order: the mean slopes s_k on (z_k, z_{k+1}) follow from the jumps,
    s_k = s_{k-1} - g_k + kappa (h_k + h_{k-1}) / 2 (kappa = sum g / Lz), up
    to one constant fixed by periodicity (sum h_k s_k = 0); psi_{k+1} =
    psi_k + h_k s_k, up to one constant fixed by the zero mean. Neighbours'
    differences are formed from local terms only, so the stiff lubrication
    that multiplies them sees no cancellation of the O(Lz) level of psi.

    Parameters
    ----------
    z : (n,) float array
        Increasing centres spanning less than Lz, units of a.
    lz : float
    g : (n,) float array
        x far-field forces in z order.
    psi : (n,) float array
        Output, units of a (times the force unit).
    """
    n = z.shape[0]
    s_tot = 0.0
    for k in range(n):
        s_tot += g[k]
    kap = s_tot / lz
    hprev = z[0] + lz - z[n - 1]
    t = 0.0
    acc = 0.0
    for k in range(n):
        hk = z[k + 1] - z[k] if k + 1 < n else z[0] + lz - z[k]
        t += -g[k] + 0.5 * kap * (hk + hprev)
        psi[k] = t
        acc += hk * t
        hprev = hk
    sig = -acc / lz
    q = 0.0
    mean = 0.0
    for k in range(n):
        hk = z[k + 1] - z[k] if k + 1 < n else z[0] + lz - z[k]
        qn = q + hk * (sig + psi[k])
        psi[k] = q
        mean += 0.5 * hk * (q + qn) - kap * hk * hk * hk / 12.0
        q = qn
    p0 = -mean / lz
    for k in range(n):
        psi[k] += p0
    return psi


@njit(cache=True, nogil=True)
def _far_velocities(g2, z, lz, cm, sxx, szz, pi, pj, mob, psi, v):
    """v = M G (n, 2): local pairs, self terms and the exact mean mode; g2 is (2n,)."""
    n = z.shape[0]
    gx = np.empty(n)
    s = 0.0
    for k in range(n):
        gx[k] = g2[2 * k]
        s += gx[k]
    _mean_field(z, lz, gx, psi)
    for k in range(n):
        v[k, 0] = sxx * g2[2 * k] + cm * (psi[k] + s / (3.0 * lz))
        v[k, 1] = szz * g2[2 * k + 1]
    for p in range(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        v[i, 0] += mob[p, 0] * g2[2 * j] + mob[p, 1] * g2[2 * j + 1]
        v[i, 1] += mob[p, 1] * g2[2 * j] + mob[p, 2] * g2[2 * j + 1]
        v[j, 0] += mob[p, 0] * g2[2 * i] + mob[p, 1] * g2[2 * i + 1]
        v[j, 1] += mob[p, 1] * g2[2 * i] + mob[p, 2] * g2[2 * i + 1]
    return v


@njit(cache=True, nogil=True)
def _apply_op(g2, z, lz, cm, sxx, szz, pi, pj, mob, lq, lub, lub_self, fixed, sd, psi, v, out):
    """The force balance T G (2n,) of the far-field forces G (2n,), exactly.

    Brady & Bossis (1988) with v = M G: a mobile sphere's row is
    G_k + sum_j L_kj v_j (v_j = 0 for fixed j), a fixed sphere's row its
    velocity v_k = (M G)_k (module doc). ``lq`` lists the pairs with a
    lubrication correction.
    """
    n = z.shape[0]
    _far_velocities(g2, z, lz, cm, sxx, szz, pi, pj, mob, psi, v)
    for k in range(n):
        if fixed[k]:
            out[2 * k] = v[k, 0]
            out[2 * k + 1] = v[k, 1]
        else:
            out[2 * k] = g2[2 * k]
            out[2 * k + 1] = g2[2 * k + 1]
            if sd:
                out[2 * k] += lub_self[0] * v[k, 0] + lub_self[1] * v[k, 1]
                out[2 * k + 1] += lub_self[1] * v[k, 0] + lub_self[2] * v[k, 1]
    if sd:
        for e in range(lq.shape[0]):
            p = lq[e]
            i = pi[p]
            j = pj[p]
            if not fixed[i]:
                out[2 * i] += lub[p, 0] * v[i, 0] + lub[p, 1] * v[i, 1]
                out[2 * i + 1] += lub[p, 1] * v[i, 0] + lub[p, 2] * v[i, 1]
                if not fixed[j]:
                    out[2 * i] += lub[p, 3] * v[j, 0] + lub[p, 4] * v[j, 1]
                    out[2 * i + 1] += lub[p, 4] * v[j, 0] + lub[p, 5] * v[j, 1]
            if not fixed[j]:
                out[2 * j] += lub[p, 0] * v[j, 0] + lub[p, 1] * v[j, 1]
                out[2 * j + 1] += lub[p, 1] * v[j, 0] + lub[p, 2] * v[j, 1]
                if not fixed[i]:
                    out[2 * j] += lub[p, 3] * v[i, 0] + lub[p, 4] * v[i, 1]
                    out[2 * j + 1] += lub[p, 4] * v[i, 0] + lub[p, 5] * v[i, 1]
    return out


@njit(cache=True, nogil=True)
def _abs_balance(g2, v, pi, pj, lq, lub, lub_self, fixed, sd, out):
    """The row scales |T| |G| (2n,) of the force balance, near-field part.

    The terms of :func:`_apply_op` summed in absolute value: |G_k| plus
    sum_j |L_kj| |v_j| on a mobile sphere (v = M G given), |v_k| on a fixed
    one. The far field's own terms (inside v) are left out, so the
    backward error ||F - T G|| / (|| |T| |G| || + ||F||) formed with it is
    an overestimate (Rigal & Gaches 1967; Arioli, Duff & Ruiz 1992).
    """
    n = v.shape[0]
    for k in range(n):
        if fixed[k]:
            out[2 * k] = abs(v[k, 0])
            out[2 * k + 1] = abs(v[k, 1])
        else:
            out[2 * k] = abs(g2[2 * k])
            out[2 * k + 1] = abs(g2[2 * k + 1])
            if sd:
                out[2 * k] += abs(lub_self[0] * v[k, 0]) + abs(lub_self[1] * v[k, 1])
                out[2 * k + 1] += abs(lub_self[1] * v[k, 0]) + abs(lub_self[2] * v[k, 1])
    if sd:
        for e in range(lq.shape[0]):
            p = lq[e]
            i = pi[p]
            j = pj[p]
            for side in range(2):
                a = i if side == 0 else j
                c = j if side == 0 else i
                if fixed[a]:
                    continue
                out[2 * a] += abs(lub[p, 0] * v[a, 0]) + abs(lub[p, 1] * v[a, 1])
                out[2 * a + 1] += abs(lub[p, 1] * v[a, 0]) + abs(lub[p, 2] * v[a, 1])
                if not fixed[c]:
                    out[2 * a] += abs(lub[p, 3] * v[c, 0]) + abs(lub[p, 4] * v[c, 1])
                    out[2 * a + 1] += abs(lub[p, 4] * v[c, 0]) + abs(lub[p, 5] * v[c, 1])
    return out


@njit(cache=True)
def _sky_col(i, n4):
    """Position of unknown i of the augmented system (layout of :func:`_assemble_reduced`)
    in the skyline order: z order, with psi_{n-1}, s_0 and S last (in this order)."""
    if i < 3:
        return i
    if i == 3:
        return n4 - 1
    if i < n4 - 2:
        return i - 1
    if i == n4 - 2:
        return n4 - 2
    if i == n4 - 1:
        return n4 - 3
    return n4


@njit(cache=True)
def _sky_row(i, n4):
    """Position of equation i (layout of :func:`_assemble_reduced`: row 3 is the zero mean,
    4 k + 2 the link psi_{k+1} - psi_k, 4 n the S row) in the skyline order.

    The zero-mean row, the cyclic link P_{n-1} and the S row come last and
    pivot on psi_{n-1}, s_0 and S: the links P_0 .. P_{n-2} leave psi only up
    to a constant, which the zero mean fixes (its pivot is ~ Lz), and the
    cyclic link then fixes s_0 (pivot ~ -Lz), so no pivot depends on the
    lubrication to be non-zero.
    """
    if i < 3:
        return i
    if i == 3:
        return n4 - 2
    if i < n4 - 2:
        return i - 1
    if i == n4 - 2:
        return n4 - 1
    if i == n4 - 1:
        return n4 - 3
    return n4


@njit(cache=True)
def _sky_entry(phase, rp, cp, v, meta, val, size):
    """Phase 0: widen the envelope in ``meta`` = (f, g) to hold (rp, cp); phase 1: add v.

    In phase 1 ``meta`` (2 size + 1,) holds each row's base in the lower
    part, each column's in the upper part and the diagonal's
    (:func:`_sky_assemble`); small arrays only, so that the hot assembly
    loops pass no others.
    """
    if phase == 0:
        if cp < rp:
            meta[rp] = min(meta[rp], cp)
        elif rp < cp:
            meta[size + cp] = min(meta[size + cp], rp)
    elif cp < rp:
        val[meta[rp] + cp] += v
    elif rp < cp:
        val[meta[size + cp] + rp] += v
    else:
        val[meta[2 * size] + rp] += v


@njit(cache=True, nogil=True)
def _sky_fill(phase, z, lz, cm, fixed, mptr, mnb, mpr, mob, lptr_l, lnb, lpr, sxx, szz, lub,
              lub_self, sd, meta, val):
    """Visit every entry of the augmented system of :func:`_assemble_reduced` once.

    The same equations (force balance with v eliminated, the 1D problem of
    the mean mode, the zero-mean and the S rows), for the far-field pairs in
    the adjacency (mptr, mnb, mpr) and the lubrication pairs in (lptr_l,
    lnb, lpr), at the positions of :func:`_sky_row` and :func:`_sky_col`;
    phase 0 finds the envelope, phase 1 adds the values
    (:func:`_sky_entry`). The force rows of sphere k are I + sum_j L_kj W_j
    over j = k and its mobile lubrication partners, one 2 x 2 block
    L_kj M_jl per far-field neighbour l of j (W_j x = v_j, as :func:`_w_row`).
    """
    n = z.shape[0]
    n4 = 4 * n
    size = n4 + 1
    s3 = 0.0
    for k in range(n):
        kn = k + 1 if k + 1 < n else 0
        kp = k - 1 if k > 0 else n - 1
        hk = z[kn] - z[k] if k + 1 < n else z[0] + lz - z[k]
        hp = z[k] - z[kp] if k > 0 else z[0] + lz - z[n - 1]
        r0 = _sky_row(4 * k, n4)  # = _sky_col(4 k): forces keep their place
        if not fixed[k]:
            _sky_entry(phase, r0, r0, 1.0, meta, val, size)
            _sky_entry(phase, r0 + 1, r0 + 1, 1.0, meta, val, size)
        nl = lptr_l[k + 1] - lptr_l[k] if sd and not fixed[k] else 0
        for e0 in range(-1, nl):
            if e0 < 0:
                j = k
                if fixed[k]:
                    lxx, lxz, lzz = 1.0, 0.0, 1.0
                elif sd:
                    lxx = lub_self[0]
                    lxz = lub_self[1]
                    lzz = lub_self[2]
                    for e in range(lptr_l[k], lptr_l[k + 1]):
                        p = lpr[e]
                        lxx += lub[p, 0]
                        lxz += lub[p, 1]
                        lzz += lub[p, 2]
                else:
                    continue
            else:
                j = lnb[lptr_l[k] + e0]
                if fixed[j]:
                    continue  # v_j = 0
                p = lpr[lptr_l[k] + e0]
                lxx = lub[p, 3]
                lxz = lub[p, 4]
                lzz = lub[p, 5]
            # v_j,x = ... + C (psi_j + S / (3 Lz))
            cp = _sky_col(4 * j + 2, n4)
            _sky_entry(phase, r0, cp, lxx * cm, meta, val, size)
            _sky_entry(phase, r0 + 1, cp, lxz * cm, meta, val, size)
            _sky_entry(phase, r0, n4, lxx * cm / (3.0 * lz), meta, val, size)
            _sky_entry(phase, r0 + 1, n4, lxz * cm / (3.0 * lz), meta, val, size)
            for e in range(mptr[j] - 1, mptr[j + 1]):
                if e < mptr[j]:
                    ll = j
                    mxx, mxz, mzz = sxx, 0.0, szz
                else:
                    ll = mnb[e]
                    p = mpr[e]
                    mxx = mob[p, 0]
                    mxz = mob[p, 1]
                    mzz = mob[p, 2]
                c0 = _sky_col(4 * ll, n4)
                _sky_entry(phase, r0, c0, lxx * mxx + lxz * mxz, meta, val, size)
                _sky_entry(phase, r0, c0 + 1, lxx * mxz + lxz * mzz, meta, val, size)
                _sky_entry(phase, r0 + 1, c0, lxz * mxx + lzz * mxz, meta, val, size)
                _sky_entry(phase, r0 + 1, c0 + 1, lxz * mxz + lzz * mzz, meta, val, size)
        # psi_{k+1} - psi_k - h_k s_k = 0
        r = _sky_row(4 * k + 2, n4)
        _sky_entry(phase, r, _sky_col(4 * kn + 2, n4), 1.0, meta, val, size)
        _sky_entry(phase, r, _sky_col(4 * k + 2, n4), -1.0, meta, val, size)
        _sky_entry(phase, r, _sky_col(4 * k + 3, n4), -hk, meta, val, size)
        if k > 0:
            # s_k - s_{k-1} + G_x,k - kappa (h_k + h_{k-1}) / 2 = 0
            r = _sky_row(4 * k + 3, n4)
            _sky_entry(phase, r, _sky_col(4 * k + 3, n4), 1.0, meta, val, size)
            _sky_entry(phase, r, _sky_col(4 * kp + 3, n4), -1.0, meta, val, size)
            _sky_entry(phase, r, r0, 1.0, meta, val, size)
            _sky_entry(phase, r, n4, -(hk + hp) / (2.0 * lz), meta, val, size)
        # zero mean: sum_k [h_k (psi_k + psi_{k+1}) / 2 - kappa h_k^3 / 12] = 0
        _sky_entry(phase, n4 - 2, _sky_col(4 * k + 2, n4), 0.5 * (hk + hp), meta, val, size)
        s3 -= hk * hk * hk / (12.0 * lz)
        # S - sum G_x = 0
        _sky_entry(phase, n4, r0, -1.0, meta, val, size)
    _sky_entry(phase, n4 - 2, n4, s3, meta, val, size)
    _sky_entry(phase, n4, n4, 1.0, meta, val, size)


@njit(cache=True, nogil=True)
def _sky_assemble(z, lz, cm, fixed, pi, pj, mob, near, lub, lubp, sxx, szz, lub_self, sd):
    """The augmented system of the far-field pairs with ``near`` and the lubrication
    pairs with ``lubp`` in skyline (envelope) storage.

    Returns (f, lptr, g, uptr, val): row p of the strictly lower part holds
    columns f[p] .. p - 1 at val[lptr[p]:lptr[p + 1]], column p of the
    strictly upper part rows g[p] .. p - 1 at val[uptr[p]:uptr[p + 1]]
    (offsets past the lower part), then the diagonal, val[-size:];
    positions as :func:`_sky_row` and :func:`_sky_col`.
    """
    n = z.shape[0]
    size = 4 * n + 1
    mptr, mnb, mpr = _adjacency(n, pi, pj, near)
    lptr_l, lnb, lpr = _adjacency(n, pi, pj, lubp)
    fg = np.empty(2 * size, np.int64)
    for p in range(size):
        fg[p] = p
        fg[size + p] = p
    dummy = np.zeros(0)
    _sky_fill(0, z, lz, cm, fixed, mptr, mnb, mpr, mob, lptr_l, lnb, lpr, sxx, szz, lub,
              lub_self, sd, fg, dummy)
    f = fg[:size].copy()
    g = fg[size:].copy()
    lptr = np.zeros(size + 1, np.int64)
    uptr = np.zeros(size + 1, np.int64)
    for p in range(size):
        lptr[p + 1] = lptr[p] + p - f[p]
    uptr[0] = lptr[size]
    for p in range(size):
        uptr[p + 1] = uptr[p] + p - g[p]
    meta = np.empty(2 * size + 1, np.int64)
    for p in range(size):
        meta[p] = lptr[p] - f[p]
        meta[size + p] = uptr[p] - g[p]
    meta[2 * size] = uptr[size]
    val = np.zeros(uptr[size] + size)
    _sky_fill(1, z, lz, cm, fixed, mptr, mnb, mpr, mob, lptr_l, lnb, lpr, sxx, szz, lub,
              lub_self, sd, meta, val)
    return f, lptr, g, uptr, val


@njit(cache=True, nogil=True)
def _sky_lu(f, lptr, g, uptr, val):
    """In-place LU without pivoting of a matrix in skyline storage (Crout order).

    A = L U with L unit lower triangular (stored over A's lower envelope)
    and U upper (over its upper envelope, diagonal in dval): no fill outside
    the envelope (Jennings 1966; George & Liu, *Computer Solution of Large
    Sparse Positive Definite Systems*, 1981, ch. 4). Row i of L and column i
    of U are inner products of earlier rows and columns. Returns -1, or the
    first position whose pivot is zero or not finite.
    """
    size = f.shape[0]
    lval = val
    uval = val
    dval = val[uptr[size]:]
    for i in range(size):
        fi = f[i]
        li = lptr[i]
        for j in range(fi, i):
            gj = g[j]
            uj = uptr[j]
            k0 = max(fi, gj)
            s = lval[li + j - fi]
            for k in range(k0, j):
                s -= lval[li + k - fi] * uval[uj + k - gj]
            lval[li + j - fi] = s / dval[j]
        gi = g[i]
        ui = uptr[i]
        for j in range(gi, i):
            fj = f[j]
            lj = lptr[j]
            k0 = max(fj, gi)
            s = uval[ui + j - gi]
            for k in range(k0, j):
                s -= lval[lj + k - fj] * uval[ui + k - gi]
            uval[ui + j - gi] = s
        k0 = max(fi, gi)
        s = dval[i]
        for k in range(k0, i):
            s -= lval[li + k - fi] * uval[ui + k - gi]
        dval[i] = s
        if not (abs(s) > 0.0 and abs(s) < np.inf):
            return i
    return -1


@njit(cache=True, nogil=True)
def _sky_solve(f, lptr, g, uptr, val, y):
    """Solve L U x = y in place (factors of :func:`_sky_lu`)."""
    size = f.shape[0]
    lval = val
    uval = val
    dval = val[uptr[size]:]
    for i in range(size):
        fi = f[i]
        li = lptr[i]
        s = y[i]
        for j in range(fi, i):
            s -= lval[li + j - fi] * y[j]
        y[i] = s
    for c in range(size - 1, -1, -1):
        xc = y[c] / dval[c]
        y[c] = xc
        gc = g[c]
        uc = uptr[c]
        for r in range(gc, c):
            y[r] -= uval[uc + r - gc] * xc
    return y


@njit(cache=True, nogil=True)
def _sky_precondition(r2, n, f, lptr, g, uptr, val, work, out):
    """z = (I + L M_p)^-1 r (2n,): the skyline solve of the augmented system with
    right side r on the force rows and 0 on the rest, read back on the forces."""
    n4 = 4 * n
    for p in range(n4 + 1):
        work[p] = 0.0
    for k in range(n):
        work[_sky_row(4 * k, n4)] = r2[2 * k]
        work[_sky_row(4 * k + 1, n4)] = r2[2 * k + 1]
    _sky_solve(f, lptr, g, uptr, val, work)
    for k in range(n):
        out[2 * k] = work[_sky_col(4 * k, n4)]
        out[2 * k + 1] = work[_sky_col(4 * k + 1, n4)]
    return out


@njit(cache=True, nogil=True)
def _gmres_sky(b, x, rtol, btol, maxiter, restart, z, lz, cm, sxx, szz, pi, pj, mob, lq, lub,
               lub_self, fixed, sd, f, lptr, g, uptr, val, pidx, binv, qi, qpair, plub):
    """:func:`_gmres` compiled, on the operator of :func:`_apply_op`, right-preconditioned
    by the skyline factors (:func:`_sky_precondition`) and, where ``pidx`` is not
    empty, the exact solve on the cut's patch after them (:func:`_cut_patch`).

    Stops when the relative residual ||b - T x|| / ||b|| is at most ``rtol``
    or the backward error ||b - T x|| / (|| |T| |x| || + ||b||)
    (:func:`_abs_balance`) at most ``btol``, both of the true residual.

    Returns (x, relative residual, backward error, preconditioner applications).
    """
    n = z.shape[0]
    size = b.shape[0]
    psi = np.empty(n)
    v2 = np.empty((n, 2))
    work = np.empty(4 * n + 1)
    t = np.empty(size)
    np_ = pidx.shape[0]
    gx = np.empty(n)
    vq = np.empty((n, 2))
    tp = np.empty(np_)
    sc = np.empty(size)
    nb = np.sqrt(np.dot(b, b))
    if nb == 0.0:
        return np.zeros(size), 0.0, 0.0, 0
    _apply_op(x, z, lz, cm, sxx, szz, pi, pj, mob, lq, lub, lub_self, fixed, sd, psi, v2, t)
    r = b - t
    nr = np.sqrt(np.dot(r, r))
    res = nr / nb
    _abs_balance(x, v2, pi, pj, lq, lub, lub_self, fixed, sd, sc)
    den = np.sqrt(np.dot(sc, sc)) + nb
    eta = nr / den
    target = max(rtol * nb, btol * den)  # the absolute residual either test accepts
    its = 0
    m = max(1, min(restart, maxiter))
    vv = np.empty((m + 1, size))  # rows are written before they are read
    zz = np.empty((m, size))
    h = np.zeros((m + 1, m))
    gg = np.zeros(m + 1)
    cs = np.zeros(m)
    sn = np.zeros(m)
    while nr > target and its < maxiter:
        mm = min(m, maxiter - its)
        beta = np.sqrt(np.dot(r, r))
        vv[0] = r / beta
        gg[:] = 0.0
        gg[0] = beta
        k_used = 0
        for k in range(mm):
            _sky_precondition(vv[k], n, f, lptr, g, uptr, val, work, zz[k])
            if np_ > 0:
                _patch_correct(zz[k], vv[k], z, lz, cm, sxx, szz, pi, pj, mob, lub, lub_self,
                               fixed, sd, pidx, binv, qi, qpair, plub, gx, psi, vq, tp)
            its += 1
            _apply_op(zz[k], z, lz, cm, sxx, szz, pi, pj, mob, lq, lub, lub_self, fixed, sd,
                      psi, v2, t)
            for i in range(k + 1):
                hik = np.dot(t, vv[i])
                h[i, k] = hik
                t -= hik * vv[i]
            hn = np.sqrt(np.dot(t, t))
            h[k + 1, k] = hn
            if hn > 0.0:
                vv[k + 1] = t / hn
            for i in range(k):
                tmp = cs[i] * h[i, k] + sn[i] * h[i + 1, k]
                h[i + 1, k] = -sn[i] * h[i, k] + cs[i] * h[i + 1, k]
                h[i, k] = tmp
            den = math.hypot(h[k, k], h[k + 1, k])
            if den == 0.0:
                cs[k] = 1.0
                sn[k] = 0.0
            else:
                cs[k] = h[k, k] / den
                sn[k] = h[k + 1, k] / den
            h[k, k] = cs[k] * h[k, k] + sn[k] * h[k + 1, k]
            h[k + 1, k] = 0.0
            gg[k + 1] = -sn[k] * gg[k]
            gg[k] = cs[k] * gg[k]
            k_used = k + 1
            if abs(gg[k + 1]) <= 0.1 * target or hn == 0.0:
                break
        # back substitution on the triangle h[:k_used, :k_used]
        y = np.zeros(k_used)
        for i in range(k_used - 1, -1, -1):
            s = gg[i]
            for j in range(i + 1, k_used):
                s -= h[i, j] * y[j]
            y[i] = s / h[i, i] if h[i, i] != 0.0 else 0.0
        for i in range(k_used):
            x = x + y[i] * zz[i]
        _apply_op(x, z, lz, cm, sxx, szz, pi, pj, mob, lq, lub, lub_self, fixed, sd, psi, v2, t)
        r = b - t
        nr = np.sqrt(np.dot(r, r))
        res = nr / nb
        if not (res < np.inf):
            eta = np.inf
            break
        _abs_balance(x, v2, pi, pj, lq, lub, lub_self, fixed, sd, sc)
        den = np.sqrt(np.dot(sc, sc)) + nb
        eta = nr / den
        target = max(rtol * nb, btol * den)
    return x, res, eta, its


@njit(cache=True, nogil=True)
def _cut_patch(z, lz, cm, fixed, pi, pj, mob, lq, lub, lub_self, sxx, szz, sd, reach):
    """The exact operator on the spheres next to the cut: (pidx, binv).

    The skyline preconditioner drops the pairs that wrap across the start of
    the z order; where such pairs exist, the spheres within ``reach`` (a)
    of the cut on either side form a patch, and its block of the exact
    operator T (:func:`_apply_op`; the mean mode between patch members in
    closed form) is inverted densely. pidx (2p,) are the patch's entries
    of a force vector, binv (2p, 2p) the inverse; a multiplicative Schwarz
    step (Smith, Bjorstad & Gropp, *Domain Decomposition*, 1996, ch. 1)
    applies it to the residual the skyline solve leaves.
    """
    n = z.shape[0]
    inp = np.zeros(n, np.bool_)
    inq = np.zeros(n, np.bool_)
    for k in range(n):
        if z[k] < z[0] + reach or z[k] > z[n - 1] - reach:
            inp[k] = True
            inq[k] = True
    # Q: the patch and the lubrication partners of its mobile spheres
    for e in range(lq.shape[0]):
        p = lq[e]
        i = pi[p]
        j = pj[p]
        if inp[i] and not fixed[i] and not fixed[j]:
            inq[j] = True
        if inp[j] and not fixed[j] and not fixed[i]:
            inq[i] = True
    qi = np.full(n, -1, np.int64)
    q = 0
    for k in range(n):
        if inq[k]:
            qi[k] = q
            q += 1
    qs = np.empty(q, np.int64)
    for k in range(n):
        if inq[k]:
            qs[qi[k]] = k
    # the mobility among Q: mean-mode polynomial, self terms, local pairs
    m = np.zeros((2 * q, 2 * q))
    for a in range(q):
        for c in range(q):
            d = abs(z[qs[a]] - z[qs[c]])
            m[2 * a, 2 * c] = cm * (d * d / (2.0 * lz) - d / 2.0 + lz / 12.0 + 1.0 / (3.0 * lz))
        m[2 * a, 2 * a] += sxx
        m[2 * a + 1, 2 * a + 1] += szz
    for p in range(pi.shape[0]):
        a = qi[pi[p]]
        c = qi[pj[p]]
        if a < 0 or c < 0:
            continue
        m[2 * a, 2 * c] += mob[p, 0]
        m[2 * a, 2 * c + 1] += mob[p, 1]
        m[2 * a + 1, 2 * c] += mob[p, 1]
        m[2 * a + 1, 2 * c + 1] += mob[p, 2]
        m[2 * c, 2 * a] += mob[p, 0]
        m[2 * c, 2 * a + 1] += mob[p, 1]
        m[2 * c + 1, 2 * a] += mob[p, 1]
        m[2 * c + 1, 2 * a + 1] += mob[p, 2]
    # T on the patch: rows of the patch spheres, columns of the patch spheres
    pl = np.empty(q, np.int64)
    npt = 0
    for a in range(q):
        if inp[qs[a]]:
            pl[npt] = a
            npt += 1
    lm = np.zeros((2 * q, 2 * q))
    for a in range(q):
        k = qs[a]
        if not inp[k]:
            continue
        if fixed[k]:
            lm[2 * a, 2 * a] = 1.0
            lm[2 * a + 1, 2 * a + 1] = 1.0
            continue
        if sd:
            lm[2 * a, 2 * a] += lub_self[0]
            lm[2 * a, 2 * a + 1] += lub_self[1]
            lm[2 * a + 1, 2 * a] += lub_self[1]
            lm[2 * a + 1, 2 * a + 1] += lub_self[2]
    for e in range(lq.shape[0]):
        p = lq[e]
        for side in range(2):
            k = pi[p] if side == 0 else pj[p]
            j = pj[p] if side == 0 else pi[p]
            a = qi[k]
            if a < 0 or not inp[k] or fixed[k]:
                continue
            lm[2 * a, 2 * a] += lub[p, 0]
            lm[2 * a, 2 * a + 1] += lub[p, 1]
            lm[2 * a + 1, 2 * a] += lub[p, 1]
            lm[2 * a + 1, 2 * a + 1] += lub[p, 2]
            if fixed[j]:
                continue
            c = qi[j]
            lm[2 * a, 2 * c] += lub[p, 3]
            lm[2 * a, 2 * c + 1] += lub[p, 4]
            lm[2 * a + 1, 2 * c] += lub[p, 4]
            lm[2 * a + 1, 2 * c + 1] += lub[p, 5]
    full = lm @ m
    bm = np.zeros((2 * npt, 2 * npt))
    pidx = np.empty(2 * npt, np.int64)
    for a in range(npt):
        ka = qs[pl[a]]
        pidx[2 * a] = 2 * ka
        pidx[2 * a + 1] = 2 * ka + 1
        for c in range(npt):
            for u in range(2):
                for w in range(2):
                    bm[2 * a + u, 2 * c + w] = full[2 * pl[a] + u, 2 * pl[c] + w]
        if not fixed[ka]:
            bm[2 * a, 2 * a] += 1.0
            bm[2 * a + 1, 2 * a + 1] += 1.0
    # what the patch's residual reads: pairs touching Q, lubrication of patch rows
    cnt = 0
    for p in range(pi.shape[0]):
        if inq[pi[p]] or inq[pj[p]]:
            cnt += 1
    qpair = np.empty(cnt, np.int64)
    cnt = 0
    for p in range(pi.shape[0]):
        if inq[pi[p]] or inq[pj[p]]:
            qpair[cnt] = p
            cnt += 1
    cnt = 0
    for e in range(lq.shape[0]):
        if inp[pi[lq[e]]] or inp[pj[lq[e]]]:
            cnt += 1
    plub = np.empty(cnt, np.int64)
    cnt = 0
    for e in range(lq.shape[0]):
        if inp[pi[lq[e]]] or inp[pj[lq[e]]]:
            plub[cnt] = lq[e]
            cnt += 1
    return pidx, np.linalg.inv(bm), qi, qpair, plub


@njit(cache=True, nogil=True)
def _patch_correct(zk, rk, z, lz, cm, sxx, szz, pi, pj, mob, lub, lub_self, fixed, sd, pidx,
                   binv, qi, qpair, plub, gx, psi, vq, tp):
    """zk += R^T B^-1 R (rk - T zk): the Schwarz step of :func:`_cut_patch`, in place.

    Only the patch's rows of T zk are formed: the velocities of Q (its
    spheres and their lubrication partners) from the pairs touching Q and
    the mean mode (:func:`_mean_field`, O(N)).
    """
    n = z.shape[0]
    s = 0.0
    for k in range(n):
        gx[k] = zk[2 * k]
        s += gx[k]
    _mean_field(z, lz, gx, psi)
    for k in range(n):
        a = qi[k]
        if a >= 0:
            vq[a, 0] = sxx * zk[2 * k] + cm * (psi[k] + s / (3.0 * lz))
            vq[a, 1] = szz * zk[2 * k + 1]
    for e in range(qpair.shape[0]):
        p = qpair[e]
        i = pi[p]
        j = pj[p]
        a = qi[i]
        if a >= 0:
            vq[a, 0] += mob[p, 0] * zk[2 * j] + mob[p, 1] * zk[2 * j + 1]
            vq[a, 1] += mob[p, 1] * zk[2 * j] + mob[p, 2] * zk[2 * j + 1]
        a = qi[j]
        if a >= 0:
            vq[a, 0] += mob[p, 0] * zk[2 * i] + mob[p, 1] * zk[2 * i + 1]
            vq[a, 1] += mob[p, 1] * zk[2 * i] + mob[p, 2] * zk[2 * i + 1]
    npt = pidx.shape[0] // 2
    for c in range(npt):
        k = pidx[2 * c] // 2
        a = qi[k]
        if fixed[k]:
            tp[2 * c] = vq[a, 0]
            tp[2 * c + 1] = vq[a, 1]
        else:
            tp[2 * c] = zk[2 * k]
            tp[2 * c + 1] = zk[2 * k + 1]
            if sd:
                tp[2 * c] += lub_self[0] * vq[a, 0] + lub_self[1] * vq[a, 1]
                tp[2 * c + 1] += lub_self[1] * vq[a, 0] + lub_self[2] * vq[a, 1]
    if sd:
        # row c of the patch for each sphere: its position among pidx
        for e in range(plub.shape[0]):
            p = plub[e]
            for side in range(2):
                k = pi[p] if side == 0 else pj[p]
                j = pj[p] if side == 0 else pi[p]
                if fixed[k]:
                    continue
                c = -1
                for u in range(npt):
                    if pidx[2 * u] == 2 * k:
                        c = u
                        break
                if c < 0:
                    continue
                a = qi[k]
                tp[2 * c] += lub[p, 0] * vq[a, 0] + lub[p, 1] * vq[a, 1]
                tp[2 * c + 1] += lub[p, 1] * vq[a, 0] + lub[p, 2] * vq[a, 1]
                if not fixed[j]:
                    b = qi[j]
                    tp[2 * c] += lub[p, 3] * vq[b, 0] + lub[p, 4] * vq[b, 1]
                    tp[2 * c + 1] += lub[p, 4] * vq[b, 0] + lub[p, 5] * vq[b, 1]
    for c in range(2 * npt):
        tp[c] = rk[pidx[c]] - tp[c]
    for c in range(2 * npt):
        acc = 0.0
        for u in range(2 * npt):
            acc += binv[c, u] * tp[u]
        zk[pidx[c]] += acc
    return zk
