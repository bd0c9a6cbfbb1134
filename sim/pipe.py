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
(pairs within r_lub, found among the same z-sorted neighbours). Written
without M^-1 as an augmented sparse system in the far-field forces G, the
velocities v and the mean-mode field psi_k = sum_j G_x,j G(z_k - z_j) at
the spheres:

    v - M_loc G - C (psi + S / (3 Lz)) e_x = 0,
    G + L v = F (mobile spheres),   v = 0 (fixed spheres: G free),

where psi is the zero-mean periodic solution of psi'' = S / Lz with a jump
-G_x,k of psi' at each sphere (S = sum G_x): the defining 1D problem of the
Green's function G, written in z order through the mean slopes s_k between
neighbours, so that no row divides by a gap. The velocities are eliminated
(v = M_loc G + C (psi + S / (3 Lz)) e_x substituted into the force balance,
:func:`_assemble_reduced`), leaving four unknowns per sphere. Every row
couples z-neighbours only, apart from S and the zero-mean row, and a sparse
LU (SuperLU; X. S. Li, ACM TOMS 31, 302, 2005) factorises it; the cyclic
wrap in z is an ordinary fill-in for its minimum-degree ordering. (Writing
the mean mode instead through prefix sums c_k = sum_{j<k} G_x,j, the
semiseparable form, gives the same product but an LU that is unstable
without pivoting and fills in with it.) The solution is then checked and,
if needed, refined by right-preconditioned GMRES (Saad & Schultz 1986) on
the exact operator, the factorisation as preconditioner (as the
near-field preconditioner of accelerated Stokesian dynamics, Sierou &
Brady 2001, but here of the whole system), until the relative residual
||b - A x|| / ||b|| is at most ``rtol``; a solve that does not get there
raises :class:`sim.linalg.HydroError`. The rpy level without fixed spheres
needs no solve: v = M F is one pass over the pairs (F = -e_z has no x
component, so the mean mode drops out).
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
           "MAX_CROSS_SECTION", "PIPE_SPACING"]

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
def _pair_mobility(x, z, pi, pj, table, hx, hz, lx, lz, out):
    """RPY_free + U of every pair (npair, 3) = (xx, xz, zz): the local far field.

    Table interpolation as :func:`sim.mobility.pair_block` (bicubic
    Lagrange; overlap form of RPY for r < 2), with dz the minimum image.
    """
    for q in range(pi.shape[0]):
        i = pi[q]
        j = pj[q]
        dz = minimum_image(z[i] - z[j], lz)
        mxx, mxz, mzz = pair_block(x[i] - x[j], dz, table, hx, hz, lx, _NO_WRAP)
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


# Layout of the augmented system: per sphere k (z-sorted) six unknowns
# [G_x, G_z, v_x, v_z, psi, s] at 6 k, then the total S = sum G_x at 6 n.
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
        Stop when the relative residual ||b - A x|| / ||b|| of the augmented
        system is at most this.
    maxiter : int
        Preconditioner applications allowed before :class:`HydroError`.
    z_precond : float, optional
        Far-field pairs with |dz| below this enter the factorised
        preconditioner (default: all pairs within z_cut, i.e. the
        factorisation is the exact operator and GMRES only checks and
        refines it).

    Attributes
    ----------
    timings : dict
        Accumulated seconds in "mobility", "lubrication", "solve".
    last : dict
        Of the last solve: "iterations" (preconditioner applications),
        "residual" (relative), "n_pairs" (far-field pairs within z_cut),
        "n_lub_pairs" (pair images in the lubrication), "lu" (which
        factorisation served: "fast", or "pivoted" when the fast one failed).
    """

    def __init__(self, box, hydro, n_mobile, *, tol=1e-10, spacing=PIPE_SPACING, r_lub=4.0,
                 gap_min=1e-6, rtol=1e-10, maxiter=200, z_precond=None):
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
        self.maxiter = int(maxiter)
        self.z_precond = None if z_precond is None else float(z_precond)
        self.lub_self = np.array(self_image_block(lx, ly, lz, self.r_lub)[:3]) if hydro == "sd" \
            else np.zeros(3)
        self.timings = {"mobility": 0.0, "lubrication": 0.0, "solve": 0.0}
        self.last = {"iterations": 0, "residual": 0.0, "n_pairs": 0, "n_lub_pairs": 0}
        self.lu_options = dict(LU_OPTIONS)

    def _sorted(self, xz_all):
        lx, _, lz = self.box
        x = np.mod(xz_all[:, 0], lx)
        z = np.mod(xz_all[:, 1], lz)
        z[z >= lz] -= lz
        order = np.argsort(z, kind="stable")
        return order, np.ascontiguousarray(x[order]), np.ascontiguousarray(z[order])

    def pairs(self, xz_all):
        """(order, x, z, pi, pj, mob): z-sorted centres, pairs within z_cut, their M blocks."""
        order, x, z = self._sorted(np.asarray(xz_all, dtype=float))
        t = self.table
        cut = t.z_cut
        npair = _count_window(z, self.box[2], cut)
        pi = np.empty(npair, np.int64)
        pj = np.empty(npair, np.int64)
        _fill_window(z, self.box[2], cut, pi, pj)
        mob = np.empty((npair, 3))
        _pair_mobility(x, z, pi, pj, t.table, t.hx, t.hz, self.box[0], self.box[2], mob)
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
            The sparse factorisation is singular, or GMRES does not reach
            ``rtol`` within ``maxiter`` preconditioner applications.
        """
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        xz_all = np.asarray(xz_all, dtype=float)
        n = len(xz_all)
        nm = self.n_mobile
        lx, ly, lz = self.box
        tm = self.timings
        t0 = time.perf_counter()
        order, x, z, pi, pj, mob = self.pairs(xz_all)
        t1 = time.perf_counter()
        tm["mobility"] += t1 - t0
        self.last = {"iterations": 0, "residual": 0.0, "n_pairs": len(pi), "n_lub_pairs": 0,
                     "lu": None}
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
        size = 4 * n + 1
        cm = 6.0 * math.pi / (lx * ly)
        tab = self.table
        args = (tab.self_xx, tab.self_zz, lub, self.lub_self, sd)
        ip, ix, dv = _assemble_reduced(z, lz, cm, fixed, pi, pj, mob, np.ones(len(pi), np.bool_),
                                       *args)
        a = sp.csr_matrix((dv, ix, ip), shape=(size, size)).tocsc()
        if self.z_precond is None or self.z_precond >= tab.z_cut:
            p = a
        else:
            near = np.abs(z[pi] - z[pj])
            near = np.minimum(near, lz - near) < self.z_precond
            ip, ix, dv = _assemble_reduced(z, lz, cm, fixed, pi, pj, mob, near, *args)
            p = sp.csr_matrix((dv, ix, ip), shape=(size, size)).tocsc()
        b = np.zeros(size)
        b[4 * np.flatnonzero(~fixed) + 1] = -1.0
        its = 0
        res = math.inf
        best = None
        err = None
        # the fast factorisation pivots only on tiny diagonals; should it
        # fail or leave GMRES short, the partially pivoted one is tried
        for kind, opts in (("fast", self.lu_options), ("pivoted", LU_PIVOTED)):
            try:
                lu = splu(p, **opts)
            except RuntimeError as exc:
                err = exc
                continue
            with np.errstate(all="ignore"):
                xs = lu.solve(b)
                if not np.all(np.isfinite(xs)):
                    xs = np.zeros(size)
                xs, r, k = _gmres(a.dot, lu.solve, b, xs, self.rtol, self.maxiter - its)
            its += k + 1
            if r < res:  # a fallback without iterations left must not undo progress
                best, res = xs, r
                self.last["lu"] = kind
            if res <= self.rtol:
                break
        xs = best
        self.last["iterations"] = its
        self.last["residual"] = res
        tm["solve"] += time.perf_counter() - t2
        if not (res <= self.rtol):
            if err is not None and not math.isfinite(res):
                raise HydroError(f"the pipe-path system is singular ({err}); the configuration "
                                 "may overlap or be singular")
            raise HydroError(f"the pipe-path solve did not converge: relative residual {res:.2e} "
                             f"after {its} iterations (tolerance {self.rtol:g})")
        vs = _velocities(xs, n, pi, pj, mob, tab.self_xx, tab.self_zz, cm, lz, np.empty((n, 2)))
        v = np.empty((n, 2))
        v[order] = vs
        return np.ascontiguousarray(v[:nm])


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


@njit(cache=True, nogil=True)
def _velocities(x4, n, pi, pj, mob, sxx, szz, cm, lz, out):
    """v = W x (N, 2): the far-field velocities of the solved forces and mean mode."""
    s = x4[4 * n]
    for k in range(n):
        out[k, 0] = sxx * x4[4 * k] + cm * (x4[4 * k + 2] + s / (3.0 * lz))
        out[k, 1] = szz * x4[4 * k + 1]
    for p in range(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        out[i, 0] += mob[p, 0] * x4[4 * j] + mob[p, 1] * x4[4 * j + 1]
        out[i, 1] += mob[p, 1] * x4[4 * j] + mob[p, 2] * x4[4 * j + 1]
        out[j, 0] += mob[p, 0] * x4[4 * i] + mob[p, 1] * x4[4 * i + 1]
        out[j, 1] += mob[p, 1] * x4[4 * i] + mob[p, 2] * x4[4 * i + 1]
    return out
