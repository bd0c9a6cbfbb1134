"""The plain numpy twins of the hydrodynamics: slow references for tests and benches.

:func:`periodic_mobility_numpy` is :func:`sim.ewald.periodic_mobility`
written the plain way, vectorised numpy with no numba and no precomputed
k-space tables, and :func:`plain_terminal_velocities` is
:func:`sim.hydro.terminal_velocities` written as a reader would first write
it (that Ewald sum, a dense inverse, a Python loop over pairs for the
lubrication). Both evaluate the closed forms directly: Beenakker's (J. Chem.
Phys. 85, 1581, 1986) Ewald sum of the Rotne-Prager-Yamakawa tensor with the
overlap correction for spheres closer than 2 (the kernels are written out in
:mod:`sim.ewald`), and Jeffrey & Onishi's (J. Fluid Mech. 139, 261, 1984)
two-sphere resistance minus its far-field part, added pairwise
(Brady & Bossis 1988). Tests check the fast paths against them on seeded
random input; ``granviz bench core`` and chart 4 of ``granviz bench --out
DIR`` time the fast paths against them. Memory grows like N^2 times the
number of images: meant for small N.
"""

from __future__ import annotations

import math

import numpy as np

# the numpy forms of the real- and reciprocal-space kernels are the ones
# sim.ewald itself evaluates to choose its cut-offs: one written form; the
# input checks are sim.ewald's so that bad input fails with the same message
from sim.ewald import (
    _SQRT_PI,
    _check_box,
    _check_points,
    _real_coeffs_np,
    _recip_weight_np,
    _wrap_min_image,
    ewald_parameters,
)

__all__ = ["periodic_mobility_numpy", "plain_terminal_velocities"]


def _tensor_np(a, b, v):
    """a I + b v_hat v_hat for stacks: a, b (...,), v (..., 3) -> (..., 3, 3)."""
    r2 = np.sum(v * v, axis=-1)
    outer = v[..., :, None] * v[..., None, :] / r2[..., None, None]
    return a[..., None, None] * np.eye(3) + b[..., None, None] * outer


def periodic_mobility_numpy(positions, box, tol=1e-10, xi=None):
    """:func:`periodic_mobility` computed the plain way: vectorised numpy, no numba.

    Same parameters and result (to rounding). Sums Beenakker's (1986)
    real-space terms over a box of lattice vectors masked to r < r_cut, the
    reciprocal terms over the full k ball with cos(k . d), and the RPY
    overlap correction for every image closer than 2, each directly from its
    closed form. Memory grows like N^2 times the number of images: meant for
    small N (tests, benchmark peer).
    """
    pos = _check_points("positions", positions)
    b = _check_box(box)
    xi_, r_cut, k_cut = ewald_parameters(b, tol, xi)
    pos = np.mod(pos, b)
    n = pos.shape[0]
    volume = float(np.prod(b))

    reach = max(r_cut, 2.0)
    nmax = np.ceil((reach + b / 2) / b).astype(int)
    grids = [np.arange(-m, m + 1) for m in nmax]
    lat = np.stack(np.meshgrid(*grids, indexing="ij"), axis=-1).reshape(-1, 3) * b

    g = 2.0 * np.pi / b
    mk = [np.arange(-int(k_cut / gi), int(k_cut / gi) + 1) for gi in g]
    kv = np.stack(np.meshgrid(*mk, indexing="ij"), axis=-1).reshape(-1, 3) * g
    kn = np.sqrt(np.sum(kv * kv, axis=1))
    keep = (kn > 0) & (kn < k_cut)
    kv, kn = kv[keep], kn[keep]
    kt = _tensor_np(_recip_weight_np(kn, xi_, volume), -_recip_weight_np(kn, xi_, volume), kv)

    def real_part(dvec, exclude_origin):
        rv = dvec[:, None, :] + lat[None, :, :]
        r = np.sqrt(np.sum(rv * rv, axis=-1))
        mask = r < r_cut
        if exclude_origin:
            mask &= r > 0
        rs = np.where(mask, r, 1.0)
        a, bb = _real_coeffs_np(rs, xi_)
        t = _tensor_np(np.where(mask, a, 0.0), np.where(mask, bb, 0.0),
                       np.where(mask[..., None], rv, 1.0))
        return t.sum(axis=1)

    def recip_part(dvec):
        c = np.cos(dvec @ kv.T)
        return np.einsum("mq,qij->mij", c, kt)

    m0 = 1.0 - 6.0 * xi_ / _SQRT_PI + 40.0 * xi_ ** 3 / (3.0 * _SQRT_PI)
    zero = np.zeros((1, 3))
    self_t = m0 * np.eye(3) + real_part(zero, True)[0] + recip_part(zero)[0]

    mob = np.zeros((3 * n, 3 * n))
    for i in range(n):
        mob[3 * i:3 * i + 3, 3 * i:3 * i + 3] = self_t
    iu, ju = np.triu_indices(n, 1)
    if iu.size:
        d = _wrap_min_image(pos[iu] - pos[ju], b)
        pt = real_part(d, False) + recip_part(d)
        rv = d[:, None, :] + lat[None, :, :]
        r = np.sqrt(np.sum(rv * rv, axis=-1))
        close = r < 2.0
        rs = np.where(close, r, 1.0)
        a = np.where(close, (1 - 9 * rs / 32) - (0.75 / rs + 0.5 / rs ** 3), 0.0)
        bb = np.where(close, 3 * rs / 32 - (0.75 / rs - 1.5 / rs ** 3), 0.0)
        pt += _tensor_np(a, bb, np.where(close[..., None], rv, 1.0)).sum(axis=1)
        for q, (i, j) in enumerate(zip(iu, ju)):
            mob[3 * i:3 * i + 3, 3 * j:3 * j + 3] = pt[q]
            mob[3 * j:3 * j + 3, 3 * i:3 * i + 3] = pt[q].T
    return mob


def plain_terminal_velocities(positions, box, hydro="sd", r_lub=4.0, gap_min=1e-6, tol=1e-10):
    """In-plane terminal velocities the plain way: direct numpy Ewald sum, inverse, solve.

    The same model as :class:`sim.hydro.HydroModel`, written as a reader
    would first write it (no table, no numba, a Python loop over pairs for
    the lubrication), used as the benchmark's reference and peer. Gravity
    is -e_z on every sphere; every sphere is mobile.

    Parameters
    ----------
    positions : (N, 3) float array
        Sphere centres of a monolayer (every y equal), units of a.
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz), units of a.
    hydro : {"rpy", "sd"}
        Far field only, or far field plus lubrication.
    r_lub, gap_min : float
        Lubrication cut-off (centre distance, a) and gap floor (a), as in
        :class:`sim.SimParams`.
    tol : float
        Ewald tolerance of :func:`periodic_mobility_numpy`.

    Returns
    -------
    (N, 2) float array
        (vx, vz) of every sphere, units of U0.
    """
    from sim.lubrication import rpy_inverse_scalars, two_sphere_resistance

    if hydro not in ("rpy", "sd"):
        raise ValueError(f"hydro must be 'rpy' or 'sd', got {hydro!r}")
    n = len(positions)
    m3 = periodic_mobility_numpy(positions, box, tol=tol)
    idx = np.ravel(np.column_stack([3 * np.arange(n), 3 * np.arange(n) + 2]))
    m = m3[np.ix_(idx, idx)]
    f = np.zeros(2 * n)
    f[1::2] = -1.0
    if hydro == "rpy":
        return (m @ f).reshape(n, 2)
    r = np.linalg.inv(m)
    lx, ly, lz = box
    ky = int(math.floor(r_lub / ly))
    shifts = [(sx * lx, k * ly, sz * lz) for sx in (-1, 0, 1) for sz in (-1, 0, 1)
              for k in range(-ky, ky + 1)]

    def blocks(s, nvec):
        x11, x12, y11, y12 = two_sphere_resistance(max(s, 2.0 + gap_min))
        i11, i12, j11, j12 = rpy_inverse_scalars(max(s, 2.0 + gap_min))
        nn = np.outer(nvec, nvec)
        eye = np.eye(3)
        a11 = (x11 - i11) * nn + (y11 - j11) * (eye - nn)
        a12 = (x12 - i12) * nn + (y12 - j12) * (eye - nn)
        return a11[np.ix_([0, 2], [0, 2])], a12[np.ix_([0, 2], [0, 2])]

    for i in range(n):
        for sh in shifts:
            s = math.sqrt(sh[0] ** 2 + sh[1] ** 2 + sh[2] ** 2)
            if 0 < s < r_lub:
                a11, a12 = blocks(max(s, 2.0 + 1e-12), np.array(sh) / s)
                r[2 * i:2 * i + 2, 2 * i:2 * i + 2] += a11 + a12
        for j in range(i + 1, n):
            d0 = positions[i] - positions[j]
            d0[0] -= lx * round(d0[0] / lx)
            d0[2] -= lz * round(d0[2] / lz)
            for sh in shifts:
                d = d0 + sh
                s = float(np.linalg.norm(d))
                if s < r_lub:
                    a11, a12 = blocks(s, d / s)
                    r[2 * i:2 * i + 2, 2 * i:2 * i + 2] += a11
                    r[2 * j:2 * j + 2, 2 * j:2 * j + 2] += a11
                    r[2 * i:2 * i + 2, 2 * j:2 * j + 2] += a12
                    r[2 * j:2 * j + 2, 2 * i:2 * i + 2] += a12
    return np.linalg.solve(r, f).reshape(n, 2)
