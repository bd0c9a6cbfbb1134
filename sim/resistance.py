"""Stokesian-dynamics resistance: far-field mobility inverse plus lubrication.

Brady & Bossis (1988), force version with rotation neglected (the
hydrodynamic level ``sd``):

    R = M^-1 + sum over pairs (periodic images included, r < r_lub) of
        [R2B_exact(r) - R2B_inf(r)],

with R2B_exact built from the Jeffrey & Onishi (1984) functions X11A, X12A,
Y11A, Y12A and R2B_inf the inverse two-sphere RPY mobility
(:mod:`sim.lubrication`). For a pair with unit vector n the 3 x 3 blocks are
A11 = dX11 nn + dY11 (I - nn) on (i, i) and (j, j), and
A12 = dX12 nn + dY12 (I - nn) on (i, j) and (j, i).

Monolayer: every centre has y = 0, so a pair's images at (dx, k Ly, dz)
come in +-k couples whose xy and zy couplings cancel; only the in-plane
(x, z) rows and columns are assembled. A sphere and its own image move
together, so only the sum (11) + (12) enters, on (i, i), once per image
(each of the +-k images once) - finite at contact, where (11) and (12)
alone are not.

The dense solves are in :mod:`sim.linalg`.
"""

from __future__ import annotations

import math

from numba import njit

from .cell import minimum_image
from .lubrication import lub_correction, self_image_correction


@njit(cache=True, inline="always")
def _add_block(r, a, b, xx, xz, zz):
    """Add the symmetric 2 x 2 block [[xx, xz], [xz, zz]] onto block (a, b) of r."""
    r[2 * a, 2 * b] += xx
    r[2 * a, 2 * b + 1] += xz
    r[2 * a + 1, 2 * b] += xz
    r[2 * a + 1, 2 * b + 1] += zz


@njit(cache=True, nogil=True)
def self_image_block(lx, ly, lz, r_lub):
    """Lubrication of a sphere with its own periodic images: one in-plane block.

    A sphere and its images move together, so (11) + (12) enters once per
    image within ``r_lub`` (:func:`sim.lubrication.self_image_correction`).

    Returns
    -------
    (float, float, float, int)
        The xx, xz and zz components (units 6 pi mu a) and the number of
        images that contributed.
    """
    ky = int(math.floor(r_lub / ly))
    kx = int(math.floor(r_lub / lx)) + 1
    kz = int(math.floor(r_lub / lz)) + 1
    rl2 = r_lub * r_lub
    sxx = 0.0
    sxz = 0.0
    szz = 0.0
    n_self = 0
    for sx in range(-kx, kx + 1):
        for sz in range(-kz, kz + 1):
            for k in range(-ky, ky + 1):
                if sx == 0 and sz == 0 and k == 0:
                    continue
                dx = sx * lx
                dy = k * ly
                dz = sz * lz
                r2 = dx * dx + dy * dy + dz * dz
                if r2 >= rl2:
                    continue
                s = math.sqrt(r2)
                cx, cy = self_image_correction(s)
                nx = dx / s
                nz = dz / s
                sxx += cy + (cx - cy) * nx * nx
                sxz += (cx - cy) * nx * nz
                szz += cy + (cx - cy) * nz * nz
                n_self += 1
    return sxx, sxz, szz, n_self


@njit(cache=True, nogil=True)
def add_lubrication(r, xz, ly, lx, lz, r_lub, gap_min):
    """Add the pairwise lubrication corrections onto the in-plane matrix r.

    Parameters
    ----------
    r : (2 n, 2 n) float array
        Far-field resistance M^-1 (in-plane), modified in place.
    xz : (n, 2) float array
        In-plane centres of all spheres (mobile first, then fixed).
    ly, lx, lz : float
        Cell sides; the y-images lie at k Ly.
    r_lub : float
        Centre distance below which corrections enter (units of a).
    gap_min : float
        Gap floor at which near-contact pairs are evaluated.

    Returns
    -------
    int
        Number of pair images that contributed (self images included).
    """
    n = xz.shape[0]
    count = 0
    ky = int(math.floor(r_lub / ly))
    kx = int(math.floor(r_lub / lx)) + 1
    kz = int(math.floor(r_lub / lz)) + 1
    rl2 = r_lub * r_lub
    # A sphere and its own images: the same block for every sphere (it
    # depends on the cell only), so sum it once.
    sxx, sxz, szz, n_self = self_image_block(lx, ly, lz, r_lub)
    for i in range(n):
        _add_block(r, i, i, sxx, sxz, szz)
        count += n_self
        for j in range(i + 1, n):
            mz = minimum_image(xz[i, 1] - xz[j, 1], lz)
            if abs(mz) >= r_lub and lz - abs(mz) >= r_lub:
                continue  # most pairs of a long pipe: far apart along z
            mx = minimum_image(xz[i, 0] - xz[j, 0], lx)
            for sx in range(-kx, kx + 1):
                dx = mx + sx * lx
                if abs(dx) >= r_lub:
                    continue
                for sz in range(-kz, kz + 1):
                    dz = mz + sz * lz
                    if abs(dz) >= r_lub:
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
                        # in-plane part of nn and of (I - nn)
                        pxx = nx * nx
                        pxz = nx * nz
                        pzz = nz * nz
                        _add_block(r, i, i, d11y + (d11x - d11y) * pxx, (d11x - d11y) * pxz,
                                   d11y + (d11x - d11y) * pzz)
                        _add_block(r, j, j, d11y + (d11x - d11y) * pxx, (d11x - d11y) * pxz,
                                   d11y + (d11x - d11y) * pzz)
                        oxx = d12y + (d12x - d12y) * pxx
                        oxz = (d12x - d12y) * pxz
                        ozz = d12y + (d12x - d12y) * pzz
                        _add_block(r, i, j, oxx, oxz, ozz)
                        _add_block(r, j, i, oxx, oxz, ozz)
                        count += 1
    return count
