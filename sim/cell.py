"""The periodic cell: wrapping, minimum images and a cell list along z, in one place.

All lengths in units of the sphere radius a. The cell is the rectangular
box [0, Lx) x [0, Ly) x [0, Lz), periodic in every direction. Every other
module takes its periodic geometry from here.
"""

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def wrap(x, length):
    """Wrap a coordinate into [0, length)."""
    y = x - length * np.floor(x / length)
    if y >= length:  # x / length rounded up to an integer: -1e-17 -> length
        y -= length
    return y


@njit(cache=True, inline="always")
def minimum_image(d, length):
    """Minimum-image component of a separation: the result lies in [-L/2, L/2]."""
    return d - length * np.rint(d / length)  # rint: round half to even, as np.round


@njit(cache=True, inline="always")
def minimum_image_inv(d, length, inv_length):
    """:func:`minimum_image` with the reciprocal of the length given (a hot loop
    multiplies instead of dividing; the rounding can differ in the last bit)."""
    return d - length * np.rint(d * inv_length)


def minimum_image_array(d, lengths):
    """:func:`minimum_image` of a numpy array, ``lengths`` broadcast over its last axis."""
    lengths = np.asarray(lengths, dtype=float)
    return d - lengths * np.rint(d / lengths)


@njit(cache=True, nogil=True)
def max_displacement(xz, xz0, lx, lz):
    """Largest minimum-image displacement between two configurations (N, 2), a."""
    best = 0.0
    for i in range(xz.shape[0]):
        dx = minimum_image(xz[i, 0] - xz0[i, 0], lx)
        dz = minimum_image(xz[i, 1] - xz0[i, 1], lz)
        d2 = dx * dx + dz * dz
        if d2 > best:
            best = d2
    return np.sqrt(best)


@njit(cache=True, nogil=True)
def n_z_cells(lz, height, max_cells):
    """Number of equal cells along periodic z, each at least ``height`` + 1e-9 tall.

    At most ``max_cells`` (taller cells are as good, and fewer cost less to
    empty); 0 when fewer than 3 fit, where a cell and its two neighbours
    would not exclude anything and callers scan all pairs instead.
    """
    nc = int(lz / (height + 1e-9))
    if nc > max_cells:
        nc = max_cells
    if nc < 3:
        return 0
    return nc


@njit(cache=True, nogil=True)
def z_cells(xz, lz, nc):
    """Sort sphere indices into ``nc`` equal cells along periodic z.

    A cell list along z only (the pipe is narrow in x): with cells of height
    h = Lz / nc, two spheres whose cells are not equal or adjacent (cyclically)
    are more than h - 1e-12 apart in z in every periodic image, because
    z is wrapped before binning.

    Parameters
    ----------
    xz : (N, 2) float array
        Positions (x, z), units of a; z need not be wrapped.
    lz : float
        Cell side along z.
    nc : int
        Number of cells (>= 3, e.g. from :func:`n_z_cells`).

    Returns
    -------
    cell : (N,) int64
        Cell of each sphere.
    start : (nc + 1,) int64
        Sphere indices of cell c are ``order[start[c]:start[c + 1]]``,
    order : (N,) int64
        in ascending order within each cell (a stable counting sort).
    """
    n = xz.shape[0]
    h = lz / nc
    cell = np.empty(n, np.int64)
    start = np.zeros(nc + 1, np.int64)
    for i in range(n):
        c = int(wrap(xz[i, 1], lz) / h)
        if c >= nc:
            c = nc - 1
        cell[i] = c
        start[c + 1] += 1
    for c in range(nc):
        start[c + 1] += start[c]
    fill = start[:nc].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = cell[i]
        order[fill[c]] = i
        fill[c] += 1
    return cell, start, order


@njit(cache=True, nogil=True)
def z_neighbours(c, nc, start, order, lo, buf):
    """Indices > ``lo`` in cell c and its two cyclic neighbours, ascending, into buf.

    Returns how many were written. Ascending order lets a cell-list scan
    visit pairs in the order of a scan over all pairs.
    """
    m = 0
    for dc in range(-1, 2):
        cc = c + dc
        if cc < 0:
            cc += nc
        elif cc >= nc:
            cc -= nc
        for q in range(start[cc], start[cc + 1]):
            k = order[q]
            if k > lo:
                # insertion: each cell is sorted, so a run of three sorted lists
                p = m
                while p > 0 and buf[p - 1] > k:
                    buf[p] = buf[p - 1]
                    p -= 1
                buf[p] = k
                m += 1
    return m
