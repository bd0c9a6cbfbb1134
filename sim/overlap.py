"""The paper's own stepping: overlap allowed, velocity-only impulses (``contact="paper"``).

Ichiki (1995) does not give its time step or its contact handling. The
author's simulator, released later as open source, steps as follows, and
this module does the same (the README's "The model" and
:class:`sim.SimParams` ``contact``):

- St' = 0: forward Euler, x' = x + v_t dt with v = v_t, and no contact
  handling at all: spheres that the terminal-velocity field drives into
  each other overlap.
- St' > 0: the exact relaxation update of St' dv/dt = v_t - v over dt
  (:func:`sim.integrate.relax_exact`), then one sweep over the pairs that
  overlap at the end of the step (centre distance r < 2, periodic images and
  wall spheres included) in which every pair that approaches gets the
  normal impulse of the contact rule and nothing else: with n the unit
  vector from j to i, w = v_i - v_j and u = w.n < 0,

      v_i' = v_i - (1 + e)/2 u n,   v_j' = v_j + (1 + e)/2 u n,

  against a fixed wall sphere v_i' = v_i - (1 + e) (v_i.n) n, with the
  restitution e of :func:`sim.collisions.restitution` (1 for the paper's
  elastic rule). Positions are not corrected and there is no event search:
  the pair stays overlapped until its relative motion separates it. A
  separating overlapped pair (u >= 0) is left alone. Pairs are visited in
  the order of an all-pairs scan (i, then j > i, then the wall spheres),
  each once per step, and each impulse sees the velocities the earlier
  ones left (equal masses; momentum is conserved pair by pair, and for
  e = 1 kinetic energy too).
- Lubrication (``hydro="sd"``) is evaluated at the surface gap
  max(r - 2, gap_min), so an overlapping pair counts as touching
  (:func:`sim.lubrication.lub_correction`); with ``contact="paper"`` the
  default gap floor is :data:`PAPER_GAP`, the author's 2.0000000001 - 2.
  The far field of an overlapping pair is the RPY overlap form
  (Rotne & Prager 1969; :mod:`sim.ewald`, :mod:`sim.mobility`).

The author's code also reflects spheres off a wall at z = 0 whenever
St' > 0, a leftover of its fluidized-bed use; in a z-periodic pipe that
would be a floor, so it is not copied: no module of :mod:`sim` has a floor.

Overlap is recorded at the end of every step: the deepest overlap depth
2 - r (units of a) and a histogram of the depth of every overlapping pair
image at every step end ("pair-steps") on the fixed log bins
:data:`OVERLAP_EDGES` (:func:`overlap_median` reads a median from it).

Pairs are found through a cell list along z (:func:`sim.cell.z_cells`,
cells at least 2 + 1e-9 tall) and visited in the order of the all-pairs
scan, so both give the same impulses bitwise (tested).
"""

import math

import numpy as np
from numba import njit

from .cell import minimum_image, n_z_cells, wrap, z_cells, z_neighbours
from .collisions import restitution
from .integrate import relax_exact

__all__ = [
    "N_OVERLAP_BINS",
    "OVERLAP_EDGES",
    "PAPER_GAP",
    "advance_paper",
    "overlap_median",
    "overlap_sweep",
]

#: Lubrication gap floor of the paper's stepping, units of a: the author's
#: code evaluates lubrication at max(r, 2.0000000001).
PAPER_GAP = 1e-10

#: Bin edges of the overlap-depth histogram, units of a: [0, 1e-12), then
#: ten bins per decade from 1e-12 to 1, then [1, 2] (2 is coincident centres).
OVERLAP_EDGES = np.concatenate(([0.0], 10.0 ** (np.arange(-120, 1) / 10.0), [2.0]))

#: Number of bins of :data:`OVERLAP_EDGES`.
N_OVERLAP_BINS = len(OVERLAP_EDGES) - 1


@njit(cache=True, inline="always")
def _bin(depth):
    """Histogram bin of an overlap depth (units of a) on :data:`OVERLAP_EDGES`."""
    k = np.searchsorted(OVERLAP_EDGES, depth, side="right") - 1
    k = max(k, 0)
    k = min(k, N_OVERLAP_BINS - 1)
    return k


@njit(cache=True, inline="always")
def _pair(xz, v, i, dx, dz, j, wall_pair, st, wet, kick, counts, res):
    """One pair image at separation (dx, dz): record its overlap, kick it if approaching.

    ``res`` accumulates [impulses, overlapping pair images, deepest depth].
    """
    if abs(dx) >= 2.0 or abs(dz) >= 2.0:
        return
    r2 = dx * dx + dz * dz
    if r2 >= 4.0:
        return
    r = math.sqrt(r2)
    depth = 2.0 - r
    counts[_bin(depth)] += 1
    res[1] += 1.0
    res[2] = max(res[2], depth)
    if not kick or r == 0.0:
        return  # coincident centres have no normal
    nx = dx / r
    nz = dz / r
    if wall_pair:
        un = v[i, 0] * nx + v[i, 1] * nz
    else:
        un = (v[i, 0] - v[j, 0]) * nx + (v[i, 1] - v[j, 1]) * nz
    if un >= 0.0:
        return  # separating (or sliding): no impulse
    e = restitution(-un, st, wet)
    if wall_pair:
        f = 1.0 + e
        v[i, 0] -= f * un * nx
        v[i, 1] -= f * un * nz
    else:
        f = 0.5 * (1.0 + e)  # 1 for the elastic rule: the normal components are exchanged
        v[i, 0] -= f * un * nx
        v[i, 1] -= f * un * nz
        v[j, 0] += f * un * nx
        v[j, 1] += f * un * nz
    res[0] += 1.0


@njit(cache=True, inline="always")
def _images(xz, v, i, mx, mz, j, wall_pair, lx, lz, st, wet, kick, counts, res):
    """Every periodic image of one pair (minimum-image separation mx, mz) closer than 2."""
    for sx in range(-1, 2):
        for sz in range(-1, 2):
            _pair(xz, v, i, mx + sx * lx, mz + sz * lz, j, wall_pair, st, wet, kick, counts,
                  res)


@njit(cache=True, nogil=True)
def overlap_sweep(xz, v, wall, lx, lz, st, wet, kick, counts, cells=True):
    """Record every overlapping pair image and, with ``kick``, apply the impulses.

    The sweep of the module docstring: pairs (mobile-mobile over their
    periodic images, mobile-wall) in all-pairs order, each overlapping
    image's depth binned into ``counts``, and with ``kick`` each
    approaching one given the contact rule's normal impulse.

    Parameters
    ----------
    xz : (N, 2) float array
        In-plane centres (x, z), units of a (not changed).
    v : (N, 2) float array
        Velocities, U0; changed in place by the impulses.
    wall : (M, 2) float array
        Fixed wall spheres (M may be 0).
    lx, lz : float
        Cell sides, a (each >= 2, so images beyond the nearest ones are
        at least 3 away and cannot overlap).
    st : float
        St' (for the wet restitution rule).
    wet : bool
        Restitution rule: False elastic, True wet (:func:`sim.collisions.restitution`).
    kick : bool
        Apply impulses (St' > 0) or only record (St' = 0).
    counts : (N_OVERLAP_BINS,) int64 array
        Histogram on :data:`OVERLAP_EDGES`, accumulated in place.
    cells : bool
        Find candidate pairs through the cell list along z (default) or
        scan all pairs; the result is bitwise the same.

    Returns
    -------
    (int, int, float)
        Impulses applied, overlapping pair images, deepest overlap (a; 0
        when none).
    """
    n = xz.shape[0]
    nw = wall.shape[0]
    res = np.zeros(3)
    nc = 0
    if cells:
        nc = n_z_cells(lz, 2.0, 2 * (n + nw) + 8)
    if nc > 0:
        cell, start, order = z_cells(xz, lz, nc)
        _, wstart, worder = z_cells(wall, lz, nc)
    else:
        cell = np.zeros(n, np.int64)
        start = order = wstart = worder = cell
    buf = np.empty(n, np.int64)
    wbuf = np.empty(nw, np.int64)
    for i in range(n):
        m = z_neighbours(cell[i], nc, start, order, i, buf) if nc > 0 else n - 1 - i
        for q in range(m):
            j = buf[q] if nc > 0 else i + 1 + q
            mx = minimum_image(xz[i, 0] - xz[j, 0], lx)
            mz = minimum_image(xz[i, 1] - xz[j, 1], lz)
            _images(xz, v, i, mx, mz, j, False, lx, lz, st, wet, kick, counts, res)
        if nw > 0:
            m = z_neighbours(cell[i], nc, wstart, worder, -1, wbuf) if nc > 0 else nw
            for q in range(m):
                k = wbuf[q] if nc > 0 else q
                mx = minimum_image(xz[i, 0] - wall[k, 0], lx)
                mz = minimum_image(xz[i, 1] - wall[k, 1], lz)
                _images(xz, v, i, mx, mz, -1, True, lx, lz, st, wet, kick, counts, res)
    return int(res[0]), int(res[1]), res[2]


@njit(cache=True, nogil=True)
def advance_paper(xz, v, vt, wall, lx, lz, st, dt, wet, counts):
    """One step of the paper's stepping (module docstring), in place.

    Parameters
    ----------
    xz : (N, 2) float array
        In-plane centres (x, z), units of a; wrapped into the cell on exit.
    v : (N, 2) float array
        Velocities, U0 (St' = 0: set to v_t).
    vt : (N, 2) float array
        Terminal velocities held over the step, U0 (not changed).
    wall : (M, 2) float array
        Fixed wall spheres.
    lx, lz : float
        Cell sides, a.
    st, dt : float
        St' (0, finite or inf) and the step, a/U0.
    wet : bool
        Restitution rule of the impulses (St' > 0).
    counts : (N_OVERLAP_BINS,) int64 array
        Overlap-depth histogram of the step end, accumulated in place.

    Returns
    -------
    (int, int, float)
        Impulses, overlapping pair images at the step end, and the deepest
        overlap then (a).
    """
    # St' = 0: v = v_t, x += v_t dt (forward Euler); finite St': exact
    # relaxation; St' = inf: ballistic
    relax_exact(xz, v, vt, dt, st)
    for i in range(xz.shape[0]):
        xz[i, 0] = wrap(xz[i, 0], lx)
        xz[i, 1] = wrap(xz[i, 1], lz)
    return overlap_sweep(xz, v, wall, lx, lz, st, wet, st > 0.0, counts)


def overlap_median(counts, edges=OVERLAP_EDGES):
    """Median overlap depth (a) read from a histogram, 0 when it is empty.

    The geometric centre of the bin that holds the median pair-step (the
    arithmetic centre for the first bin [0, 1e-12)): within a factor
    10^0.05 = 1.12 of the exact median on :data:`OVERLAP_EDGES`.

    Parameters
    ----------
    counts : (K,) int array
        Counts per bin.
    edges : (K + 1,) float array
        Bin edges, a.
    """
    c = np.asarray(counts, dtype=np.int64).reshape(-1)
    e = np.asarray(edges, dtype=float).reshape(-1)
    if e.shape != (c.size + 1,):
        raise ValueError(f"edges must have len(counts) + 1 = {c.size + 1} values, got {e.size}")
    total = int(c.sum())
    if total == 0:
        return 0.0
    k = int(np.searchsorted(np.cumsum(c), 0.5 * total))
    lo, hi = float(e[k]), float(e[k + 1])
    return 0.5 * (lo + hi) if lo <= 0.0 else math.sqrt(lo * hi)
