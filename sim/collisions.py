"""Hard-core contacts, resolved at the moment of contact.

Within one time step every sphere follows
its exact relaxation trajectory (:mod:`sim.integrate`, whose weights
:func:`sim.integrate.relax_factors` are used here) with v_t held; an
event-driven sweep finds the earliest contact of any pair (periodic images
and fixed wall spheres included), advances every sphere to that moment,
resolves the contact, and repeats until the step is used up. Candidate
pairs come from a cell list along z (:func:`sim.cell.z_cells`) and are
visited in the order of an all-pairs scan, so the events are bitwise those
of the all-pairs sweep.

Contact rules (equal masses, centre distance 2 at contact, n the unit
vector between the centres, u_n the approach speed):

- St' > 0 (inertia): a normal impulse with restitution e, the normal
  relative velocity -u_n becomes e u_n: v_i' = v_i - (1 + e)/2 (w.n) n,
  v_j' = v_j + (1 + e)/2 (w.n) n with w = v_i - v_j; against a fixed wall
  sphere v_i' = v_i - (1 + e) (v_i.n) n. Elastic (e = 1, the paper's rule:
  kinetic energy and momentum conserved to round-off) or wet, e =
  exp(-35 / St_impact), St_impact = St' u_n (:func:`restitution`).
- Resting (finite St' > 0, ``rest_speed`` > 0): a contact whose rebound
  e u_n would be slower than ``rest_speed``, or a pair's second contact
  within one step, joins the resting pairs instead. Their normal relative
  velocities are held by projected Gauss-Seidel (:func:`_hold_resting`) on
  v and on v_t, so the exact relaxation keeps them; the event search skips
  them, and a pair that no longer touches (gap > REST_GAP) is let go.
- St' = 0 (no inertia, v = v_t): a contact constraint removes the
  approaching normal relative velocity (both spheres take the mean normal
  velocity; against the wall the normal component is removed).

The earliest contact of a pair is found by safe advancement: the pair's
surface gap h(tau) = |d(tau)| - 2 satisfies h'' >= -B with
B = |w - w_t| / St' (the curvature of the relaxation trajectory; B = 0 for
straight motion), so h(tau + s) >= h + h' s - B s^2 / 2 and stepping to the
first root of that lower bound never passes a contact. Near a transversal
contact the steps shrink like Newton steps.
"""

import math

import numpy as np
from numba import njit

from .cell import minimum_image, n_z_cells, wrap, z_cells, z_neighbours
from .integrate import relax_factors

#: surface gap (units of a) below which two spheres count as touching
CONTACT_EPS = 1e-12
#: normal approach speed (units of U0) below which a touching pair rests
#: (over a step of 0.1 it closes the gap by at most 1e-11)
APPROACH_EPS = 1e-10
#: overlap depth (units of a) past which the end-of-step check pushes apart
REPAIR_DEPTH = 1e-10
#: surface gap (units of a) up to which a resting pair still counts as in contact
REST_GAP = 1e-6
#: PGS tolerance on the normal relative velocity of resting pairs (U0)
REST_TOL = 1e-10
#: sweep cap of the resting projection
REST_SWEEPS = 1000
#: resting partners a sphere can have (6 touch an equal sphere in the plane)
REST_MARKS = 8
#: earlier partners remembered per sphere within a step (the repeat rule)
REST_HISTORY = 4
#: Legendre et al. (2006): e = exp(-WET_STOKES / St_impact)
WET_STOKES = 35.0


@njit(cache=True, inline="always")
def _traj(d0x, d0z, wx, wz, wtx, wtz, tau, st, straight):
    """Relative separation d(tau) and velocity d'(tau) of a pair."""
    if straight:
        return d0x + wx * tau, d0z + wz * tau, wx, wz
    g, e = relax_factors(tau, st)
    ux = wx - wtx
    uz = wz - wtz
    return (d0x + wtx * tau + ux * g, d0z + wtz * tau + uz * g,
            wtx + ux * e, wtz + uz * e)


@njit(cache=True)
def contact_time(d0x, d0z, wx, wz, wtx, wtz, st, t_max, straight):
    """Earliest time in [0, t_max) at which the pair touches while approaching.

    Parameters
    ----------
    d0x, d0z : float
        Separation x_i - x_j (image chosen by the caller), units of a.
    wx, wz, wtx, wtz : float
        Relative velocity w = v_i - v_j and relative terminal velocity, U0.
    st : float
        Effective Stokes number (ignored when ``straight``).
    t_max : float
        Length of the interval searched, a/U0.
    straight : bool
        True for straight-line motion (St' = 0 or inf).

    Returns
    -------
    float
        Contact time; -1.0 when there is none before t_max; -2.0 when the
        search did not converge (then the caller checks for overlaps).
    """
    # Fast rejection: |d'| <= W over the interval (d' is a convex
    # combination of w and w_t on a relaxation trajectory).
    r0 = math.sqrt(d0x * d0x + d0z * d0z)
    wn = math.sqrt(wx * wx + wz * wz)
    if straight:
        big_w = wn
        curv = 0.0
    else:
        big_w = max(wn, math.sqrt(wtx * wtx + wtz * wtz))
        curv = math.sqrt((wx - wtx) ** 2 + (wz - wtz) ** 2) / st
    if r0 - 2.0 > big_w * t_max:
        return -1.0
    tau = 0.0
    for _ in range(2000):
        dx, dz, ddx, ddz = _traj(d0x, d0z, wx, wz, wtx, wtz, tau, st, straight)
        r = math.sqrt(dx * dx + dz * dz)
        h = r - 2.0
        hp = (dx * ddx + dz * ddz) / r
        if h <= CONTACT_EPS:
            if hp < -APPROACH_EPS:
                return tau
            if curv == 0.0:
                return -1.0  # resting or separating on a straight line
            # Resting contact: the earliest moment the approach speed can
            # exceed APPROACH_EPS, from h'' >= -B.
            s = max((hp + 2.0 * APPROACH_EPS) / curv, 1e-15 * (1.0 + tau))
            tau += s
            if tau >= t_max:
                return -1.0
            continue
        if curv == 0.0:
            if hp >= 0.0:
                return -1.0  # straight line moving apart: never comes back
            s = h / (-hp)
        else:
            root = math.sqrt(hp * hp + 2.0 * curv * h)
            if hp < 0.0:
                s = 2.0 * h / (root - hp)
            else:
                s = (hp + root) / curv
            if s < 1e-15 * (1.0 + tau):
                s = 1e-15 * (1.0 + tau)
        tau += s
        if tau >= t_max:
            return -1.0
    return -2.0  # not resolved: the caller runs the end-of-step overlap check


@njit(cache=True)
def _move_all(xz, v, vt, tau, st, straight):
    """Advance every sphere by tau along its trajectory (exact update, :mod:`sim.integrate`)."""
    if straight:
        for i in range(xz.shape[0]):
            xz[i, 0] += v[i, 0] * tau
            xz[i, 1] += v[i, 1] * tau
        return
    g, e = relax_factors(tau, st)
    for i in range(xz.shape[0]):
        for c in range(2):
            dv = v[i, c] - vt[i, c]
            xz[i, c] += vt[i, c] * tau + dv * g
            v[i, c] = vt[i, c] + dv * e


@njit(cache=True, inline="always")
def _is_resting(rmark, rcount, i, code):
    """Whether (i, code) is a resting pair (code = j, or -2 - k for wall sphere k)."""
    for q in range(rcount[i]):
        if rmark[i, q] == code:
            return True
    return False


@njit(cache=True, inline="always")
def _scan_pair(dmx, dmz, wx, wz, wtx, wtz, lx, lz, reach, half_x, st, best, straight,
               wall_pair, skip_own):
    """Earliest contact of one pair over its periodic images, before ``best``.

    (dmx, dmz) is the minimum-image separation; ``skip_own`` leaves out the
    minimum image itself (a resting pair, held apart by its constraint).
    Returns (time or -1, unresolved).
    """
    found = -1.0
    unresolved = False
    for sx in range(-1, 2):
        dx = dmx + sx * lx
        if wall_pair:
            if abs(dx) > reach:
                continue
        elif abs(dx) > reach or (sx != 0 and abs(dx) > half_x + reach):
            continue
        for sz in range(-1, 2):
            if skip_own and sx == 0 and sz == 0:
                continue
            dz = dmz + sz * lz
            if abs(dz) > reach or dx * dx + dz * dz > reach * reach:
                continue
            t = contact_time(dx, dz, wx, wz, wtx, wtz, st, best, straight)
            if t == -2.0:
                unresolved = True
            if t >= 0.0 and t < best:
                best = t
                found = t
    return found, unresolved


@njit(cache=True)
def _cell_lists(xz, wall, lz, nc):
    """Cell lists along z of the mobile and the wall spheres (empty when nc = 0)."""
    n = xz.shape[0]
    nw = wall.shape[0]
    if nc > 0:
        cell, start, order = z_cells(xz, lz, nc)
        _, wstart, worder = z_cells(wall, lz, nc)
    else:
        cell = np.zeros(n, np.int64)
        start = np.zeros(1, np.int64)
        order = np.zeros(n, np.int64)
        wstart = np.zeros(1, np.int64)
        worder = np.zeros(nw, np.int64)
    return cell, start, order, wstart, worder, np.empty(n, np.int64), np.empty(nw, np.int64)


@njit(cache=True)
def _earliest_event(xz, v, vt, wall, lx, lz, st, t_max, straight, cells, rmark, rcount):
    """Earliest contact of a mobile-mobile pair (with images) or a mobile-wall pair.

    Candidate pairs come from a cell list along z whose cells are at least
    as tall as the largest reach 2 + 2 max|v| t_max (``cells``; otherwise
    all pairs). Pairs are visited in the order of the all-pairs scan (i,
    then mobile j > i, then wall spheres), and a pair outside the
    neighbouring cells is one the all-pairs scan skips by its reach test,
    so both give bitwise the same event.

    Returns (time, i, j, unresolved); j <= -2 is wall sphere -2 - j, i = -1
    when nothing happens before t_max.
    """
    n = xz.shape[0]
    nw = wall.shape[0]
    best = t_max
    bi = -1
    bj = -1
    unresolved = False
    # speed bound of each sphere over the interval (|v(tau)| <= max(|v|, |v_t|))
    wmax = np.empty(n)
    wtop = 0.0
    for i in range(n):
        wmax[i] = math.sqrt(max(v[i, 0] ** 2 + v[i, 1] ** 2, vt[i, 0] ** 2 + vt[i, 1] ** 2))
        wtop = max(wtop, wmax[i])
    nc = 0
    if cells:
        nc = n_z_cells(lz, 2.0 + 2.0 * wtop * t_max, 2 * (n + nw) + 8)
    cell, start, order, wstart, worder, buf, wbuf = _cell_lists(xz, wall, lz, nc)
    half_x = 0.5 * lx
    for i in range(n):
        reach_i = wmax[i] * best
        if nc > 0:
            m = z_neighbours(cell[i], nc, start, order, i, buf)
        else:
            m = n - 1 - i
        for q in range(m):
            j = buf[q] if nc > 0 else i + 1 + q
            reach = 2.0 + reach_i + wmax[j] * best
            mx = minimum_image(xz[i, 0] - xz[j, 0], lx)
            if abs(mx) > reach and lx - abs(mx) > reach:
                continue
            mz = minimum_image(xz[i, 1] - xz[j, 1], lz)
            if abs(mz) > reach and lz - abs(mz) > reach:
                continue
            skip = rcount[i] > 0 and _is_resting(rmark, rcount, i, j)
            t, unres = _scan_pair(mx, mz, v[i, 0] - v[j, 0], v[i, 1] - v[j, 1],
                                  vt[i, 0] - vt[j, 0], vt[i, 1] - vt[j, 1], lx, lz, reach,
                                  half_x, st, best, straight, False, skip)
            if unres:
                unresolved = True
            if t >= 0.0:
                best = t
                bi = i
                bj = j
        if nw > 0:
            if nc > 0:
                m = z_neighbours(cell[i], nc, wstart, worder, -1, wbuf)
            else:
                m = nw
            for q in range(m):
                k = wbuf[q] if nc > 0 else q
                reach = 2.0 + reach_i
                mx = minimum_image(xz[i, 0] - wall[k, 0], lx)
                mz = minimum_image(xz[i, 1] - wall[k, 1], lz)
                skip = rcount[i] > 0 and _is_resting(rmark, rcount, i, -2 - k)
                t, unres = _scan_pair(mx, mz, v[i, 0], v[i, 1], vt[i, 0], vt[i, 1], lx, lz,
                                      reach, half_x, st, best, straight, True, skip)
                if unres:
                    unresolved = True
                if t >= 0.0:
                    best = t
                    bi = i
                    bj = -2 - k
    return best, bi, bj, unresolved


def earliest_event(xz, v, vt, wall, lx, lz, st, t_max, cells=True):
    """The next contact event of a configuration (for tests and benchmarks).

    Parameters
    ----------
    xz, v, vt : (N, 2) float arrays
        Positions (a), velocities and terminal velocities (U0).
    wall : (M, 2) float array
        Fixed wall spheres.
    lx, lz, st, t_max : float
        Cell sides (a), St', and the interval searched (a/U0).
    cells : bool
        Find candidate pairs through the cell list along z (as the
        simulation does) or scan all pairs.

    Returns
    -------
    (float, int, int, bool)
        Time of the event (t_max if none), i, j (-1, -1 if none; j <= -2 is
        wall sphere -2 - j) and whether some search did not converge.
    """
    xz, v, vt, wall = (np.ascontiguousarray(a, dtype=float) for a in (xz, v, vt, wall))
    n = xz.shape[0]
    straight = st == 0.0 or math.isinf(st)
    return _earliest_event(xz, v, vt, wall.reshape(-1, 2), float(lx), float(lz), float(st),
                           float(t_max), straight, bool(cells),
                           np.zeros((n, REST_MARKS), np.int64), np.zeros(n, np.int64))


@njit(cache=True)
def restitution(un, st, wet):
    """Normal restitution coefficient of a contact with approach speed ``un`` (U0).

    Elastic (the paper's rule): 1. Wet: e = exp(-35 / St_impact) with the
    impact Stokes number St_impact = St' u_n, the fit of Legendre, Daniel &
    Guiraud (2006, Phys. Fluids 18, 103301, their e / e_max) to the
    measurements of Gondret, Lance & Petit (2002, Phys. Fluids 14, 643),
    where a sphere no longer rebounds below St_impact of about 10
    (e(10) = 0.03). In the units here (a, U0, a/U0), St' u_n is the
    particle Stokes number of the impact. St' = inf gives 1.
    """
    if not wet or math.isinf(st):
        return 1.0
    s = st * un
    if s <= 0.0:
        return 0.0
    return math.exp(-WET_STOKES / s)


@njit(cache=True)
def _resolve(xz, v, wall, i, j, lx, lz, st, wet, e_fixed=-1.0):
    """Apply the contact rule to pair (i, j); j <= -2 is wall sphere -2 - j.

    Normal impulse with restitution e (:func:`restitution`, or ``e_fixed``
    when >= 0): the normal relative velocity -u_n becomes e u_n. Returns
    (u_n, e); nothing changes when the pair is not approaching (u_n <= 0).
    """
    if j >= 0:
        dx = minimum_image(xz[i, 0] - xz[j, 0], lx)
        dz = minimum_image(xz[i, 1] - xz[j, 1], lz)
    else:
        k = -2 - j
        dx = minimum_image(xz[i, 0] - wall[k, 0], lx)
        dz = minimum_image(xz[i, 1] - wall[k, 1], lz)
    r = math.sqrt(dx * dx + dz * dz)
    nx = dx / r
    nz = dz / r
    if j >= 0:
        un = (v[i, 0] - v[j, 0]) * nx + (v[i, 1] - v[j, 1]) * nz
        if un >= 0.0:
            return -un, 1.0
        e = restitution(-un, st, wet) if e_fixed < 0.0 else e_fixed
        f = 0.5 * (1.0 + e)  # 1 for the elastic rule: the normal components are exchanged
        v[i, 0] -= f * un * nx
        v[i, 1] -= f * un * nz
        v[j, 0] += f * un * nx
        v[j, 1] += f * un * nz
    else:
        un = v[i, 0] * nx + v[i, 1] * nz
        if un >= 0.0:
            return -un, 1.0
        e = restitution(-un, st, wet) if e_fixed < 0.0 else e_fixed
        f = 1.0 + e
        v[i, 0] -= f * un * nx
        v[i, 1] -= f * un * nz
    return -un, e


@njit(cache=True)
def _resolve_e(xz, v, wall, i, j, lx, lz, e):
    """:func:`_resolve` with restitution e."""
    return _resolve(xz, v, wall, i, j, lx, lz, 1.0, False, e)


@njit(cache=True)
def _in_rest(rest, n_rest, i, j):
    for c in range(n_rest):
        if rest[c, 0] == i and rest[c, 1] == j:
            return True
    return False


@njit(cache=True)
def _partners(rest, n_rest, i):
    k = 0
    for c in range(n_rest):
        if rest[c, 0] == i:
            k += 1
    return k


@njit(cache=True)
def _approach(xz, v, wall, i, j, lx, lz):
    """Normal approach speed u_n (U0, > 0 approaching) of pair (i, j) at its minimum image."""
    if j >= 0:
        dx = minimum_image(xz[i, 0] - xz[j, 0], lx)
        dz = minimum_image(xz[i, 1] - xz[j, 1], lz)
        wx = v[i, 0] - v[j, 0]
        wz = v[i, 1] - v[j, 1]
    else:
        k = -2 - j
        dx = minimum_image(xz[i, 0] - wall[k, 0], lx)
        dz = minimum_image(xz[i, 1] - wall[k, 1], lz)
        wx = v[i, 0]
        wz = v[i, 1]
    r = math.sqrt(dx * dx + dz * dz)
    return -(wx * dx + wz * dz) / r


@njit(cache=True)
def _pgs(v, pi, pj, pnx, pnz, pb, m, tol, max_sweeps):
    """Projected Gauss-Seidel on normal relative velocities, in place.

    For every pair c of the list (j <= -2: a fixed wall sphere) the normal
    relative velocity u = (v_i - v_j).n is raised to its bound b_c where it
    is below b_c - tol, by equal and opposite normal impulses (equal
    masses; against the wall only v_i changes), sweeping until no pair
    changes: the velocity nearest to v (kinetic-energy metric) with
    u >= b_c - tol on every pair (Moreau 1988; Jean 1999, Comput. Methods
    Appl. Mech. Eng. 177, 235). Returns the number of sweeps made.
    """
    sweeps = 0
    for _ in range(max_sweeps):
        sweeps += 1
        changed = False
        for c in range(m):
            i = pi[c]
            j = pj[c]
            nx = pnx[c]
            nz = pnz[c]
            b = pb[c]
            if j >= 0:
                un = (v[i, 0] - v[j, 0]) * nx + (v[i, 1] - v[j, 1]) * nz
                if un < b - tol:
                    d = un - b
                    v[i, 0] -= 0.5 * d * nx
                    v[i, 1] -= 0.5 * d * nz
                    v[j, 0] += 0.5 * d * nx
                    v[j, 1] += 0.5 * d * nz
                    changed = True
            else:
                un = v[i, 0] * nx + v[i, 1] * nz
                if un < b - tol:
                    d = un - b
                    v[i, 0] -= d * nx
                    v[i, 1] -= d * nz
                    changed = True
        if not changed:
            break
    return sweeps


@njit(cache=True)
def touching_pairs(xz, wall, lx, lz, cells=True):
    """Pairs whose surface gap (minimum image) is below 1e-9, in all-pairs order.

    Candidates from the cell list along z with cells at least 2 + 1e-9
    tall (``cells``), else all pairs; the order is i, then mobile j > i,
    then wall spheres, either way.

    Returns
    -------
    (m, pi, pj, pnx, pnz)
        Count and arrays (length >= m): i, j (j <= -2 for wall sphere
        -2 - j) and the unit normal from j to i.
    """
    n = xz.shape[0]
    nw = wall.shape[0]
    cap = 8 * n + 16
    pi = np.empty(cap, np.int64)
    pj = np.empty(cap, np.int64)
    pnx = np.empty(cap)
    pnz = np.empty(cap)
    nc = 0
    if cells:
        nc = n_z_cells(lz, 2.0 + 1e-9, 2 * (n + nw) + 8)
    cell, start, order, wstart, worder, buf, wbuf = _cell_lists(xz, wall, lz, nc)
    m = 0
    for i in range(n):
        if nc > 0:
            mm = z_neighbours(cell[i], nc, start, order, i, buf)
            if nw > 0:
                mw = z_neighbours(cell[i], nc, wstart, worder, -1, wbuf)
            else:
                mw = 0
        else:
            mm = n - 1 - i
            mw = nw
        for q in range(mm + mw):
            if q < mm:
                j = buf[q] if nc > 0 else i + 1 + q
                dx = minimum_image(xz[i, 0] - xz[j, 0], lx)
                dz = minimum_image(xz[i, 1] - xz[j, 1], lz)
                code = j
            else:
                k = wbuf[q - mm] if nc > 0 else q - mm
                dx = minimum_image(xz[i, 0] - wall[k, 0], lx)
                dz = minimum_image(xz[i, 1] - wall[k, 1], lz)
                code = -2 - k
            if abs(dx) > 2.0 + 1e-9 or abs(dz) > 2.0 + 1e-9:
                continue
            r = math.sqrt(dx * dx + dz * dz)
            if r - 2.0 < 1e-9 and m < cap:
                pi[m] = i
                pj[m] = code
                pnx[m] = dx / r
                pnz[m] = dz / r
                m += 1
    return m, pi, pj, pnx, pnz


@njit(cache=True)
def project_contacts(xz, v, wall, lx, lz, max_sweeps=500, cells=True):
    """Kinematic contact constraint on every touching pair at once (St' = 0).

    Projected Gauss-Seidel (:func:`_pgs`) over the pairs whose surface gap
    is below 1e-9 (:func:`touching_pairs`): approaching normal relative
    velocity is removed (both spheres take the mean normal velocity;
    against the wall the normal component goes) until no touching pair
    approaches faster than APPROACH_EPS. Solving all contacts of a cluster
    here, rather than one event at a time, keeps jammed clusters from
    exhausting the event budget.

    Returns the number of sweeps made.
    """
    m, pi, pj, pnx, pnz = touching_pairs(xz, wall, lx, lz, cells)
    return _pgs(v, pi, pj, pnx, pnz, np.zeros(m), m, APPROACH_EPS, max_sweeps)


@njit(cache=True)
def _prune_rest(xz, wall, rest, n_rest, lx, lz):
    """Drop resting pairs that no longer touch (gap > REST_GAP) or are invalid; keeps order."""
    n = xz.shape[0]
    nw = wall.shape[0]
    m = 0
    for c in range(n_rest):
        i = rest[c, 0]
        j = rest[c, 1]
        if i < 0 or i >= n or j >= n or j == i or (j < 0 and -2 - j >= nw) or j == -1:
            continue
        if 0 <= j < i:  # the event search looks a pair up under its lower index
            i, j = j, i
        if j >= 0:
            dx = minimum_image(xz[i, 0] - xz[j, 0], lx)
            dz = minimum_image(xz[i, 1] - xz[j, 1], lz)
        else:
            dx = minimum_image(xz[i, 0] - wall[-2 - j, 0], lx)
            dz = minimum_image(xz[i, 1] - wall[-2 - j, 1], lz)
        if math.sqrt(dx * dx + dz * dz) - 2.0 > REST_GAP:
            continue
        rest[m, 0] = i
        rest[m, 1] = j
        m += 1
    return m


@njit(cache=True)
def _kinetic(v):
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1]
    return 0.5 * s


@njit(cache=True)
def _hold_resting(xz, v, vt, vtc, wall, rest, n_rest, lx, lz, dt, rmark, rcount):
    """Resting constraints on v and on vtc (from vt); marks the pairs they hold.

    Every resting pair's normal relative velocity u is kept >= b by
    projected Gauss-Seidel (:func:`_pgs`), b = -h / dt for a surface gap
    h >= 0 (a pair a little apart may close its gap but not overshoot it
    within the step: no projection is more than dt apart) and b =
    min(-h / dt, REST_TOL) for an overlap, which the tolerance leaves
    (b <= REST_TOL keeps the bounds feasible to within the tolerance: a
    rigid motion satisfies b <= 0).
    Constraining v_t as well makes the relaxation St' dv/dt = P v_t - v
    keep the constraint with the normals held: v(tau) is a convex
    combination of v and P v_t, both of which satisfy it, so the exact
    update of :mod:`sim.integrate` still applies and the gap stays >= 0.
    Only the pairs both projections satisfy to REST_TOL enter ``rmark``
    (skipped by the event search); a pair the sweep cap leaves violated is
    found by the event search like any other. Returns the kinetic energy
    the projection of v removed (per sphere mass, U0^2).
    """
    pi = np.empty(n_rest, np.int64)
    pj = np.empty(n_rest, np.int64)
    pnx = np.empty(n_rest)
    pnz = np.empty(n_rest)
    pb = np.empty(n_rest)
    for c in range(n_rest):
        i = rest[c, 0]
        j = rest[c, 1]
        if j >= 0:
            dx = minimum_image(xz[i, 0] - xz[j, 0], lx)
            dz = minimum_image(xz[i, 1] - xz[j, 1], lz)
        else:
            dx = minimum_image(xz[i, 0] - wall[-2 - j, 0], lx)
            dz = minimum_image(xz[i, 1] - wall[-2 - j, 1], lz)
        r = math.sqrt(dx * dx + dz * dz)
        pi[c] = i
        pj[c] = j
        pnx[c] = dx / r
        pnz[c] = dz / r
        pb[c] = min(REST_TOL, (2.0 - r) / dt)
    ke = _kinetic(v)
    _pgs(v, pi, pj, pnx, pnz, pb, n_rest, REST_TOL, REST_SWEEPS)
    removed = ke - _kinetic(v)
    for i in range(vt.shape[0]):
        vtc[i, 0] = vt[i, 0]
        vtc[i, 1] = vt[i, 1]
    _pgs(vtc, pi, pj, pnx, pnz, pb, n_rest, REST_TOL, REST_SWEEPS)
    rcount[:] = 0
    for c in range(n_rest):
        i = pi[c]
        j = pj[c]
        if j >= 0:
            uv = (v[i, 0] - v[j, 0]) * pnx[c] + (v[i, 1] - v[j, 1]) * pnz[c]
            ut = (vtc[i, 0] - vtc[j, 0]) * pnx[c] + (vtc[i, 1] - vtc[j, 1]) * pnz[c]
        else:
            uv = v[i, 0] * pnx[c] + v[i, 1] * pnz[c]
            ut = vtc[i, 0] * pnx[c] + vtc[i, 1] * pnz[c]
        if uv >= pb[c] - REST_TOL and ut >= pb[c] - REST_TOL and rcount[i] < REST_MARKS:
            rmark[i, rcount[i]] = j
            rcount[i] += 1
    return removed


@njit(cache=True)
def _seen(hist, i, code):
    """Whether sphere i collided with partner ``code`` earlier in this step."""
    for q in range(hist.shape[1]):
        if hist[i, q] == code:
            return True
    return False


@njit(cache=True)
def _remember(hist, hpos, i, code):
    hist[i, hpos[i]] = code
    hpos[i] = (hpos[i] + 1) % hist.shape[1]


@njit(cache=True)
def repair_overlaps(xz, wall, lx, lz):
    """Push overlapping pairs apart to contact.

    Returns (number of pairs pushed, deepest overlap found, units of a).

    A safety net only, run at the end of a step when the event cap was hit
    or a contact search did not converge (or every step on request): the
    event sweep otherwise keeps every gap >= -1e-12. The count is reported
    by the simulation and tested to stay zero in the paper runs.
    """
    n = xz.shape[0]
    count = 0
    depth = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            dx = minimum_image(xz[i, 0] - xz[j, 0], lx)
            if abs(dx) >= 2.0:
                continue
            dz = minimum_image(xz[i, 1] - xz[j, 1], lz)
            if abs(dz) >= 2.0:
                continue
            r = math.sqrt(dx * dx + dz * dz)
            if r < 2.0 and r > 0.0:
                depth = max(depth, 2.0 - r)
            if r < 2.0 - REPAIR_DEPTH and r > 0.0:
                push = 0.5 * (2.0 - r)
                xz[i, 0] += push * dx / r
                xz[i, 1] += push * dz / r
                xz[j, 0] -= push * dx / r
                xz[j, 1] -= push * dz / r
                count += 1
        for k in range(wall.shape[0]):
            dx = minimum_image(xz[i, 0] - wall[k, 0], lx)
            dz = minimum_image(xz[i, 1] - wall[k, 1], lz)
            r = math.sqrt(dx * dx + dz * dz)
            if r < 2.0 and r > 0.0:
                depth = max(depth, 2.0 - r)
            if r < 2.0 - REPAIR_DEPTH and r > 0.0:
                xz[i, 0] += (2.0 - r) * dx / r
                xz[i, 1] += (2.0 - r) * dz / r
                count += 1
    return count, depth


@njit(cache=True, nogil=True)
def advance_contacts(xz, v, vt, wall, lx, lz, st, dt, max_events, check, rest_speed, wet,
                     rest, n_rest, stats):
    """Advance the mobile spheres over one step dt with contacts, in place.

    Parameters
    ----------
    xz : (N, 2) float array
        In-plane positions (x, z), units of a; wrapped into the cell on exit.
    v : (N, 2) float array
        Velocities, U0. For St' = 0 they are set to v_t first and then only
        changed by contact constraints.
    vt : (N, 2) float array
        Terminal velocities held over the step, U0 (not changed).
    wall : (M, 2) float array
        Fixed wall spheres (M may be 0).
    lx, lz : float
        Cell sides.
    st : float
        Effective Stokes number (0, finite, or inf).
    dt : float
        Step, a/U0.
    max_events : int
        Cap on contact events in one step; past it the remaining motion is
        done without events and overlaps are repaired (counted).
    check : bool
        Run the end-of-step overlap check every step. Without it the check
        runs only when it can find something: after the event cap, or when
        a contact search did not converge. (The last sweep of a step bounds
        every pair's motion over the rest of the step, so a pair it passed
        over cannot overlap by the end of it.)
    rest_speed : float
        Resting threshold, U0 (finite St' > 0 only; 0 turns resting off):
        a contact whose rebound speed e u_n would be below it, or a pair's
        second contact within one step, comes to rest (module docstring).
    wet : bool
        Restitution rule: False elastic, True wet (:func:`restitution`).
    rest : (K, 2) int64 array
        Resting pairs (i, j), i < j, j <= -2 for wall sphere -2 - j; rows
        [0, n_rest) are valid on entry and on exit. K caps their number.
    n_rest : int
    stats : (>= 3,) float array
        Accumulates [0] steps that hit ``max_events``, [1] kinetic energy
        removed by resting (per sphere mass, U0^2), [2] contacts that came
        to rest.

    Returns
    -------
    (int, int, float, int)
        Number of contact events, number of overlap repairs, the deepest
        overlap seen at the end of the step (before any repair; 0 when the
        check did not run), and the number of resting pairs.
    """
    n = xz.shape[0]
    straight = st == 0.0 or math.isinf(st)
    elastic = st > 0.0
    resting = elastic and not straight and rest_speed > 0.0
    if st == 0.0:
        for i in range(n):
            v[i, 0] = vt[i, 0]
            v[i, 1] = vt[i, 1]
    rmark = np.empty((n, REST_MARKS), np.int64)
    rcount = np.zeros(n, np.int64)
    vtc = vt
    if resting:
        vtc = vt.copy()
        n_rest = _prune_rest(xz, wall, rest, n_rest, lx, lz)
        if n_rest > 0:
            stats[1] += _hold_resting(xz, v, vt, vtc, wall, rest, n_rest, lx, lz, dt, rmark,
                                      rcount)
    else:
        n_rest = 0
    hist = np.full((n, REST_HISTORY), -1, np.int64)  # -1 is no partner's code
    hpos = np.zeros(n, np.int64)
    t_left = dt
    n_events = 0
    while True:
        tau, i, j, unres = _earliest_event(xz, v, vtc, wall, lx, lz, st, t_left, straight,
                                           True, rmark, rcount)
        if unres:
            check = True
        if i < 0:
            _move_all(xz, v, vtc, t_left, st, straight)
            break
        _move_all(xz, v, vtc, tau, st, straight)
        t_left -= tau
        if resting:
            again = _seen(hist, i, j)
            _remember(hist, hpos, i, j)
            if j >= 0:
                _remember(hist, hpos, j, i)
            un = _approach(xz, v, wall, i, j, lx, lz)
            e = restitution(un, st, wet)
            held = _in_rest(rest, n_rest, i, j)
            room = n_rest < rest.shape[0] and _partners(rest, n_rest, i) < REST_MARKS
            if held:
                # a resting pair its projection left approaching: inelastic
                ke = _kinetic(v)
                _resolve_e(xz, v, wall, i, j, lx, lz, 0.0)
                stats[1] += ke - _kinetic(v)
            elif (again or e * un < rest_speed) and room:
                rest[n_rest, 0] = i
                rest[n_rest, 1] = j
                n_rest += 1
                stats[2] += 1
            else:
                _resolve_e(xz, v, wall, i, j, lx, lz, e)
            if n_rest > 0:
                # (an impulse on a sphere of a resting cluster must not
                # drive it into its resting partners either)
                stats[1] += _hold_resting(xz, v, vt, vtc, wall, rest, n_rest, lx, lz, dt,
                                          rmark, rcount)
        elif elastic:
            _resolve(xz, v, wall, i, j, lx, lz, st, wet, -1.0)
        else:
            project_contacts(xz, v, wall, lx, lz)
        n_events += 1
        if n_events >= max_events:
            _move_all(xz, v, vtc, t_left, st, straight)
            check = True
            stats[0] += 1
            break
    repairs = 0
    depth = 0.0
    if check:
        repairs, depth = repair_overlaps(xz, wall, lx, lz)
    for i in range(n):
        xz[i, 0] = wrap(xz[i, 0], lx)
        xz[i, 1] = wrap(xz[i, 1], lz)
    return n_events, repairs, depth, n_rest


@njit(cache=True, nogil=True)
def advance(xz, v, vt, wall, lx, lz, st, dt, max_events, check=False):
    """:func:`advance_contacts` with the elastic rule and no resting.

    Returns (number of contact events, overlap repairs, deepest overlap).
    """
    stats = np.zeros(3)
    ev, rep, depth, _ = advance_contacts(xz, v, vt, wall, lx, lz, st, dt, max_events, check,
                                         0.0, False, np.zeros((0, 2), np.int64), 0, stats)
    return ev, rep, depth


@njit(cache=True, nogil=True)
def min_gap(xz, wall, lx, lz):
    """Smallest surface gap (units of a) over all pairs, images and wall."""
    n = xz.shape[0]
    best = np.inf
    for i in range(n):
        for j in range(i + 1, n):
            mx = minimum_image(xz[i, 0] - xz[j, 0], lx)
            mz = minimum_image(xz[i, 1] - xz[j, 1], lz)
            for sx in range(-1, 2):
                for sz in range(-1, 2):
                    dx = mx + sx * lx
                    dz = mz + sz * lz
                    g = math.sqrt(dx * dx + dz * dz) - 2.0
                    if g < best:
                        best = g
        for k in range(wall.shape[0]):
            dx = minimum_image(xz[i, 0] - wall[k, 0], lx)
            dz = minimum_image(xz[i, 1] - wall[k, 1], lz)
            g = math.sqrt(dx * dx + dz * dz) - 2.0
            if g < best:
                best = g
    return best
