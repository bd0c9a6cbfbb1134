"""Fast path for the periodic mobility of a monolayer in a fixed cell.

The periodic Rotne-Prager-Yamakawa pair mobility (Beenakker 1986, see
:mod:`sim.ewald`) depends only on the separation vector d. For a monolayer
(every centre at y = 0) d = (dx, 0, dz), and only the in-plane components
xx, xz, zz matter (by the y -> -y symmetry the y rows decouple). So the
pair mobility is split as

    M_per(d) = M_RPY,far(d) + Rem(d),

where M_RPY,far is the free-space far-form RPY tensor of the nearest image,
analytic and singular only at d = 0, and the remainder Rem (all other
images, the Ewald k-space part and the zero-flux back flow) is smooth in
the minimum-image cell. Rem is tabulated once per cell on a grid over
0 <= dx <= Lx/2, 0 <= dz <= Lz/2 (xx and zz are even in dx and dz, xz is
odd in both) and read back by bicubic Lagrange interpolation; the
analytic part is added back exactly, and the RPY overlap correction for
r < 2 is added for every image that overlaps.

The error of the table against the direct Ewald sum is measured by
:func:`table_error` and bounded in the tests (max relative error of a pair
block <= 1e-6 at the default spacing).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from . import ewald
from .cell import minimum_image, minimum_image_inv


@njit(cache=True, inline="always")
def _rpy_far_scalars(r):
    """A(r), B(r) of the far-form RPY tensor A I + B rr (Rotne & Prager 1969)."""
    ir = 1.0 / r
    ir3 = ir * ir * ir
    return 0.75 * ir + 0.5 * ir3, 0.75 * ir - 1.5 * ir3


@njit(cache=True, inline="always")
def _rpy_overlap_scalars(r):
    """A(r), B(r) of the overlap-form RPY tensor for r < 2 (Rotne & Prager 1969)."""
    return 1.0 - 9.0 * r / 32.0, 3.0 * r / 32.0


@njit(cache=True, inline="always")
def _lagrange4(t):
    """Cubic Lagrange weights for nodes -1, 0, 1, 2 at offset t in [0, 1)."""
    w0 = -t * (t - 1.0) * (t - 2.0) / 6.0
    w1 = (t + 1.0) * (t - 1.0) * (t - 2.0) / 2.0
    w2 = -(t + 1.0) * t * (t - 2.0) / 2.0
    w3 = (t + 1.0) * t * (t - 1.0) / 6.0
    return w0, w1, w2, w3


@njit(cache=True, inline="always")
def pair_block(dx, dz, table, hx, hz, lx, lz, want_xx=True):
    """In-plane periodic pair mobility block for separation (dx, dz).

    Parameters
    ----------
    dx, dz : float
        Separation x_i - x_j (any image; reduced to the minimum image here).
    table : (nx + 5, nz + 5, 3) float array
        Remainder Rem (xx, xz, zz) on the grid (i - 2) hx, (k - 2) hz.
    hx, hz : float
        Grid spacings, hx = Lx / (2 nx), hz = Lz / (2 nz).
    lx, lz : float
        Cell sides.
    want_xx : bool
        False skips the xx component (returned as 0): settling under a
        force along z needs only xz and zz.

    Returns
    -------
    (float, float, float)
        M_xx, M_xz, M_zz in units of 1/(6 pi mu a).
    """
    dx = minimum_image(dx, lx)
    dz = minimum_image(dz, lz)
    ax = abs(dx)
    az = abs(dz)
    sgn = 1.0
    if (dx < 0.0) != (dz < 0.0):
        sgn = -1.0
    ux = ax / hx
    uz = az / hz
    i = int(ux)
    k = int(uz)
    if i > table.shape[0] - 5:
        i = table.shape[0] - 5
    if k > table.shape[1] - 5:
        k = table.shape[1] - 5
    wx0, wx1, wx2, wx3 = _lagrange4(ux - i)
    wz0, wz1, wz2, wz3 = _lagrange4(uz - k)
    # node index of offset -1 is (i - 1) + 2 = i + 1; table[ix, iz, c]
    rxx = 0.0
    rxz = 0.0
    rzz = 0.0
    for a in range(4):
        wa = wx0 if a == 0 else (wx1 if a == 1 else (wx2 if a == 2 else wx3))
        ia = i + 1 + a
        sxx = 0.0
        if want_xx:
            sxx = (wz0 * table[ia, k + 1, 0] + wz1 * table[ia, k + 2, 0]
                   + wz2 * table[ia, k + 3, 0] + wz3 * table[ia, k + 4, 0])
        sxz = (wz0 * table[ia, k + 1, 1] + wz1 * table[ia, k + 2, 1]
               + wz2 * table[ia, k + 3, 1] + wz3 * table[ia, k + 4, 1])
        szz = (wz0 * table[ia, k + 1, 2] + wz1 * table[ia, k + 2, 2]
               + wz2 * table[ia, k + 3, 2] + wz3 * table[ia, k + 4, 2])
        rxx += wa * sxx
        rxz += wa * sxz
        rzz += wa * szz
    r = math.sqrt(dx * dx + dz * dz)
    a_, b_ = _rpy_far_scalars(r)
    nx = dx / r
    nz = dz / r
    mxx = a_ + b_ * nx * nx + rxx
    mxz = b_ * nx * nz + sgn * rxz
    mzz = a_ + b_ * nz * nz + rzz
    # RPY overlap correction (overlap form minus far form) for every image
    # closer than 2: only the minimum image can be, unless a side is < 4.
    if lx >= 4.0 and lz >= 4.0:
        if r < 2.0:
            ao, bo = _rpy_overlap_scalars(r)
            mxx += (ao - a_) + (bo - b_) * nx * nx
            mxz += (bo - b_) * nx * nz
            mzz += (ao - a_) + (bo - b_) * nz * nz
        return mxx, mxz, mzz
    for sx in range(-1, 2):
        for sz in range(-1, 2):
            ex = dx + sx * lx
            ez = dz + sz * lz
            rr = math.sqrt(ex * ex + ez * ez)
            if rr < 2.0:
                ao, bo = _rpy_overlap_scalars(rr)
                af, bf = _rpy_far_scalars(rr)
                mx = ex / rr
                mz = ez / rr
                mxx += (ao - af) + (bo - bf) * mx * mx
                mxz += (bo - bf) * mx * mz
                mzz += (ao - af) + (bo - bf) * mz * mz
    return mxx, mxz, mzz


@njit(cache=True, nogil=True)
def inplane_mobility(xz, table, hx, hz, lx, lz, sxx, szz, out):
    """Assemble the (2N, 2N) in-plane mobility [x0, z0, x1, z1, ...] into out.

    Self blocks are the periodic self mobility diag(sxx, szz); pair blocks
    come from :func:`pair_block`.
    """
    n = xz.shape[0]
    for i in range(n):
        out[2 * i, 2 * i] = sxx
        out[2 * i, 2 * i + 1] = 0.0
        out[2 * i + 1, 2 * i] = 0.0
        out[2 * i + 1, 2 * i + 1] = szz
        for j in range(i + 1, n):
            mxx, mxz, mzz = pair_block(xz[i, 0] - xz[j, 0], xz[i, 1] - xz[j, 1],
                                       table, hx, hz, lx, lz)
            out[2 * i, 2 * j] = mxx
            out[2 * i, 2 * j + 1] = mxz
            out[2 * i + 1, 2 * j] = mxz
            out[2 * i + 1, 2 * j + 1] = mzz
            out[2 * j, 2 * i] = mxx
            out[2 * j, 2 * i + 1] = mxz
            out[2 * j + 1, 2 * i] = mxz
            out[2 * j + 1, 2 * i + 1] = mzz
    return out


@njit(cache=True, nogil=True)
def rpy_settling_velocity(xz, table, hx, hz, lx, lz, szz, out):
    """v = M F for F = -e_z on every sphere, without forming M: (N, 2) into out.

    Only the xz and zz components of each pair block are needed. The same
    interpolation as :func:`pair_block`, unrolled for this hot loop (faster,
    measured by ``granviz bench core``); cells with a side below 4, where more than one image
    of a pair can overlap, take the general :func:`pair_block`.
    """
    n = xz.shape[0]
    for i in range(n):
        out[i, 0] = 0.0
        out[i, 1] = -szz
    if lx < 4.0 or lz < 4.0:
        for i in range(n):
            for j in range(i + 1, n):
                _, mxz, mzz = pair_block(xz[i, 0] - xz[j, 0], xz[i, 1] - xz[j, 1],
                                         table, hx, hz, lx, lz, False)
                out[i, 0] -= mxz
                out[i, 1] -= mzz
                out[j, 0] -= mxz
                out[j, 1] -= mzz
        return out
    ihx = 1.0 / hx
    ihz = 1.0 / hz
    ilx = 1.0 / lx
    ilz = 1.0 / lz
    imax = table.shape[0] - 5
    kmax = table.shape[1] - 5
    for i in range(n):
        xi = xz[i, 0]
        zi = xz[i, 1]
        vx = 0.0
        vz = 0.0
        for j in range(i + 1, n):
            dx = xi - xz[j, 0]
            dz = zi - xz[j, 1]
            dx = minimum_image_inv(dx, lx, ilx)
            dz = minimum_image_inv(dz, lz, ilz)
            sgn = 1.0 if (dx < 0.0) == (dz < 0.0) else -1.0
            ux = abs(dx) * ihx
            uz = abs(dz) * ihz
            ii = min(int(ux), imax)
            k = min(int(uz), kmax)
            wx0, wx1, wx2, wx3 = _lagrange4(ux - ii)
            wz0, wz1, wz2, wz3 = _lagrange4(uz - k)
            t0 = table[ii + 1]
            t1 = table[ii + 2]
            t2 = table[ii + 3]
            t3 = table[ii + 4]
            rxz = (wx0 * (wz0 * t0[k + 1, 1] + wz1 * t0[k + 2, 1] + wz2 * t0[k + 3, 1]
                          + wz3 * t0[k + 4, 1])
                   + wx1 * (wz0 * t1[k + 1, 1] + wz1 * t1[k + 2, 1] + wz2 * t1[k + 3, 1]
                            + wz3 * t1[k + 4, 1])
                   + wx2 * (wz0 * t2[k + 1, 1] + wz1 * t2[k + 2, 1] + wz2 * t2[k + 3, 1]
                            + wz3 * t2[k + 4, 1])
                   + wx3 * (wz0 * t3[k + 1, 1] + wz1 * t3[k + 2, 1] + wz2 * t3[k + 3, 1]
                            + wz3 * t3[k + 4, 1]))
            rzz = (wx0 * (wz0 * t0[k + 1, 2] + wz1 * t0[k + 2, 2] + wz2 * t0[k + 3, 2]
                          + wz3 * t0[k + 4, 2])
                   + wx1 * (wz0 * t1[k + 1, 2] + wz1 * t1[k + 2, 2] + wz2 * t1[k + 3, 2]
                            + wz3 * t1[k + 4, 2])
                   + wx2 * (wz0 * t2[k + 1, 2] + wz1 * t2[k + 2, 2] + wz2 * t2[k + 3, 2]
                            + wz3 * t2[k + 4, 2])
                   + wx3 * (wz0 * t3[k + 1, 2] + wz1 * t3[k + 2, 2] + wz2 * t3[k + 3, 2]
                            + wz3 * t3[k + 4, 2]))
            r = math.sqrt(dx * dx + dz * dz)
            a_, b_ = _rpy_far_scalars(r)
            nx = dx / r
            nz = dz / r
            mxz = b_ * nx * nz + sgn * rxz
            mzz = a_ + b_ * nz * nz + rzz
            if r < 2.0:  # RPY overlap form (only the minimum image can overlap)
                ao, bo = _rpy_overlap_scalars(r)
                mxz += (bo - b_) * nx * nz
                mzz += (ao - a_) + (bo - b_) * nz * nz
            vx -= mxz
            vz -= mzz
            out[j, 0] -= mxz
            out[j, 1] -= mzz
        out[i, 0] += vx
        out[i, 1] += vz
    return out


class MobilityTable:
    """Tabulated periodic in-plane pair mobility of one cell.

    Parameters
    ----------
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz), units of a.
    tol : float
        Ewald tolerance of the tabulated values.
    spacing : float
        Target grid spacing (units of a); the actual spacings divide Lx/2
        and Lz/2 exactly.

    Attributes
    ----------
    table : (nx + 5, nz + 5, 3) float array
        Remainder Rem (xx, xz, zz), units of 1/(6 pi mu a).
    hx, hz : float
    self_xx, self_zz : float
        Periodic self mobility components.
    build_seconds : float
        Wall time the build took.
    """

    def __init__(self, box, tol=1e-10, spacing=0.1):
        import time
        t0 = time.perf_counter()
        self.box = tuple(float(b) for b in box)
        lx, ly, lz = self.box
        self.tol = float(tol)
        nx = max(2, int(math.ceil(lx / 2.0 / spacing)))
        nz = max(2, int(math.ceil(lz / 2.0 / spacing)))
        self.hx = lx / 2.0 / nx
        self.hz = lz / 2.0 / nz
        gx = (np.arange(nx + 5) - 2) * self.hx
        gz = (np.arange(nz + 5) - 2) * self.hz
        dxg, dzg = np.meshgrid(gx, gz, indexing="ij")
        # Rem is smooth at d = 0 but inf - inf there; nodes within 1 of the
        # origin are never read for non-overlapping pairs (|d| >= 2), so
        # they take the value at a point nudged away from the singularity.
        r = np.hypot(dxg, dzg)
        nudge = r < 1e-8
        dxe = np.where(nudge, 1e-4, dxg)
        d = np.stack([dxe.ravel(), np.zeros(dxe.size), dzg.ravel()], axis=1)
        m = ewald.periodic_pair_tensors(d, self.box, tol=tol)
        rr = np.linalg.norm(d, axis=1)
        a_ = 0.75 / rr + 0.5 / rr**3
        b_ = 0.75 / rr - 1.5 / rr**3
        nxv = d[:, 0] / rr
        nzv = d[:, 2] / rr
        rem = np.empty((3, d.shape[0]))
        rem[0] = m[:, 0, 0] - (a_ + b_ * nxv * nxv)
        rem[1] = m[:, 0, 2] - b_ * nxv * nzv
        rem[2] = m[:, 2, 2] - (a_ + b_ * nzv * nzv)
        self.table = np.ascontiguousarray(rem.reshape(3, nx + 5, nz + 5).transpose(1, 2, 0))
        s = ewald.periodic_self_tensor(self.box, tol=tol)
        self.self_xx = float(s[0, 0])
        self.self_zz = float(s[2, 2])
        self.build_seconds = time.perf_counter() - t0

    @property
    def args(self):
        """Arguments (table, hx, hz, lx, lz) of the njit kernels."""
        return self.table, self.hx, self.hz, self.box[0], self.box[2]

    def mobility(self, xz):
        """(2N, 2N) in-plane mobility of in-plane positions xz (N, 2)."""
        xz = np.ascontiguousarray(xz, dtype=float)
        out = np.empty((2 * len(xz), 2 * len(xz)))
        return inplane_mobility(xz, *self.args, self.self_xx, self.self_zz, out)


@lru_cache(maxsize=16)
def mobility_table(box, tol=1e-10, spacing=0.1):
    """The :class:`MobilityTable` of a cell, built once and kept (per process)."""
    return MobilityTable(box, tol=tol, spacing=spacing)


def inplane_from_full(m3):
    """(3N, 3N) mobility -> (2N, 2N) in-plane block ordered [x0, z0, x1, ...]."""
    n = m3.shape[0] // 3
    idx = np.empty(2 * n, dtype=int)
    idx[0::2] = 3 * np.arange(n)
    idx[1::2] = 3 * np.arange(n) + 2
    return m3[np.ix_(idx, idx)]


def table_error(box, xz, tol=1e-10, spacing=0.1):
    """Max relative error of a pair block, table against the direct Ewald sum.

    Parameters
    ----------
    box : sequence of 3 float
    xz : (N, 2) float array
        In-plane positions (x, z).

    Returns
    -------
    float
        max over pairs i != j of ||M_tab,ij - M_ewald,ij||_F / ||M_ewald,ij||_F.
    """
    tab = mobility_table(tuple(box), tol, spacing)
    mt = tab.mobility(xz)
    pos = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
    md = inplane_from_full(ewald.periodic_mobility(pos, box, tol=tol))
    n = len(xz)
    worst = 0.0
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            bt = mt[2 * i:2 * i + 2, 2 * j:2 * j + 2]
            bd = md[2 * i:2 * i + 2, 2 * j:2 * j + 2]
            worst = max(worst, np.linalg.norm(bt - bd) / np.linalg.norm(bd))
    return worst
