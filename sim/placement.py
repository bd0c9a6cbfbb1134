"""Random non-overlapping initial placement of a monolayer (zero velocities, from a seed).

Random sequential addition of discs of radius 1 in the periodic x-z plane
from a seeded generator. A configuration denser than the densest packing
of discs (pi / (2 sqrt 3) ~ 0.9069 area fraction) is refused at once;
one that random addition cannot reach within the attempt budget (random
sequential addition jams near 0.547) is refused within about a second.
"""

import math
import time

import numpy as np

from .cell import minimum_image_array


HEX_PACKING = math.pi / (2.0 * math.sqrt(3.0))


def wall_positions(box):
    """Centres (M, 2) of the fixed wall: touching spheres along z at x = 0."""
    lx, _, lz = box
    m = int(math.floor(lz / 2.0))
    if m < 1:
        return np.zeros((0, 2))
    z = (np.arange(m) + 0.5) * (lz / m)
    return np.column_stack([np.zeros(m), z])


def _min_dist2(cand, placed, lx, lz):
    """Squared minimum-image distances of candidates (K, 2) to placed (P, 2)."""
    d = minimum_image_array(cand[:, None, :] - placed[None, :, :], (lx, lz))
    return np.min(np.einsum("kpc,kpc->kp", d, d), axis=1)


def random_placement(n, box, seed, wall=None, max_seconds=1.0):
    """Random non-overlapping in-plane centres (N, 2) = (x, z).

    Parameters
    ----------
    n : int
        Number of spheres.
    box : tuple of 3 float
        Cell sides (Lx, Ly, Lz), units of a.
    seed : int
        Seed of ``numpy.random.default_rng``.
    wall : (M, 2) float array, optional
        Fixed spheres the new ones must not overlap.
    max_seconds : float
        Time budget before giving up.

    Raises
    ------
    ValueError
        When the spheres cannot be placed (too dense, or random addition
        failed within the budget).
    """
    lx, _, lz = box
    wall = np.zeros((0, 2)) if wall is None else np.asarray(wall, float)
    area = lx * lz
    phi = (n + len(wall)) * math.pi / area
    if phi > HEX_PACKING:
        raise ValueError(
            f"cannot place n = {n} spheres{' and the wall' if len(wall) else ''} in a "
            f"{lx:g} x {lz:g} monolayer: area fraction {phi:.3f} exceeds the densest "
            f"disc packing {HEX_PACKING:.4f}")
    rng = np.random.default_rng(seed)
    placed = np.empty((0, 2))
    if len(wall):
        placed = wall.copy()
    n_wall = len(placed)
    t0 = time.perf_counter()
    batch = 64
    attempts = 0
    while len(placed) - n_wall < n:
        cand = rng.random((batch, 2)) * np.array([lx, lz])
        attempts += batch
        if len(placed):
            ok = _min_dist2(cand, placed, lx, lz) >= 4.0
        else:
            ok = np.ones(batch, bool)
        hit = np.flatnonzero(ok)
        if len(hit):
            placed = np.vstack([placed, cand[hit[0]]])
            continue
        if time.perf_counter() - t0 > max_seconds:
            raise ValueError(
                f"cannot place n = {n} spheres in a {lx:g} x {lz:g} monolayer by random "
                f"addition: placed {len(placed) - n_wall} after {attempts} attempts "
                f"(area fraction {phi:.3f}; random addition jams near 0.547)")
    return placed[n_wall:].copy()


def find_overlap(xz, lx, lz, tol=1e-9):
    """First overlapping pair of in-plane centres (minimum image), or None.

    Parameters
    ----------
    xz : (N, 2) float array
        In-plane centres (x, z), units of a.
    lx, lz : float
        Cell sides.
    tol : float
        Pairs closer than 2 - tol overlap.

    Returns
    -------
    None or (int, int, float)
        Indices i < j and their centre distance.
    """
    xz = np.asarray(xz, dtype=float)
    for i in range(len(xz) - 1):
        d = minimum_image_array(xz[i + 1:] - xz[i], (lx, lz))
        r = np.hypot(d[:, 0], d[:, 1])
        bad = np.flatnonzero(r < 2.0 - tol)
        if len(bad):
            return i, i + 1 + int(bad[0]), float(r[bad[0]])
    return None
