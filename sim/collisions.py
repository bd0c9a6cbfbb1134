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
  velocities are held on v and on v_t (:func:`_hold_resting`) by the exact
  projection of each resting cluster (the contact LCP, by projected
  Gauss-Seidel and, where that does not converge, by proximal steps on
  A + 1e-6 I, each solved by block principal pivoting or, where that
  wanders, projected Newton), so the exact relaxation keeps them (after an
  event only the clusters of its two spheres are projected again, on v and
  v_t alike, so both keep the same rows); the event search skips
  them, a pair whose unconstrained motion separates it is let go by the
  projection (zero impulse) and leaves the list once its gap exceeds REST_GAP.
- Deferred rests (``rest_overlap`` > 0): a contact that comes to rest
  while its overlap by the end of the step is bounded by ``rest_overlap``,
  u_n t_left + B t_left^2 / 2 <= rest_overlap (the lower bound on the gap
  below, from contact), joins the resting pairs without a projection: it
  moves on, overlapping by at most that, until the next projection of its
  cluster (at the latest the next step's) holds it there. Every other
  rest, and every impulse on a sphere of a resting cluster, projects its
  clusters at once, deferred pairs included. The projection pushes the
  overlap out at no more than REST_PUSH (:func:`_rest_rows`): v keeps the
  push as a separation speed, a rebound its inertia carries on, and
  REST_PUSH bounds it at a tenth of the default ``rest_speed``, which
  counts slower rebounds as none. Held at b = 0 instead, the overlapping
  rows are degenerate and the cluster solves slow down. In the plugs of
  the N = 120 pipe most rests defer (~80 % at 1e-4 a), so a step projects
  a cluster about once instead of once per rest: contacts cost 0.24-0.47x
  as much at 1e-3 a (``granviz bench plug``).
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
#: how far (units of a) the end-of-step repair may push a sphere before its cell list
#: (cells 2 + 2 REPAIR_MOVE tall) no longer covers every pair it must check
REPAIR_MOVE = 0.25
#: overlap (units of a) a resting pair may keep to the next step, whose bound
#: pushes it out (the solver's accuracy, REST_TOL dt and REST_REG lambda dt,
#: leaves up to a few 1e-10); deeper, the end-of-step repair runs
REST_SLOP = 1e-9
#: largest speed (U0) at which a deferred rest's overlap is pushed out: a tenth of
#: the default rest_speed (the rebound it leaves in v; SimParams.rest_overlap)
REST_PUSH = 1e-3
#: surface gap (units of a) up to which a resting pair still counts as in contact
REST_GAP = 1e-6
#: PGS tolerance on the normal relative velocity of resting pairs (U0)
REST_TOL = 1e-10
#: Gauss-Seidel sweeps of a resting cluster before its exact (direct) solve
REST_SWEEPS = 200
#: resting partners a sphere can have (6 touch an equal sphere in the plane)
REST_MARKS = 8
#: exchanges of one pivoting solve of the resting LCP before projected Newton takes over
REST_PIVOTS = 40
#: projected Newton steps of the resting LCP before it gives up (to Gauss-Seidel)
REST_NEWTON = 200
#: projected Newton steps without halving the violation after which it stops
REST_STALL = 8
#: proximal shift of the resting LCP's direct solve (redundant contacts and closed
#: rings make A singular; each proximal step solves A + REST_REG I)
REST_REG = 1e-6
#: smallest shift: the proximal steps shrink theirs by 100 while they converge slowly
REST_REG_MIN = 1e-12
#: proximal steps of the resting LCP's direct solve before it settles for the last
REST_PROX = 50
#: flag bit of a resting pair whose cluster needed the direct solve
REST_HARD = 2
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
def _curvature(v, vt, i, j, st):
    """B = |w - w_t| / St' of pair (i, j) (U0^2 / a; module docstring), j <= -2 a wall sphere."""
    if j >= 0:
        ux = v[i, 0] - v[j, 0] - vt[i, 0] + vt[j, 0]
        uz = v[i, 1] - v[j, 1] - vt[i, 1] + vt[j, 1]
    else:
        ux = v[i, 0] - vt[i, 0]
        uz = v[i, 1] - vt[i, 1]
    return math.sqrt(ux * ux + uz * uz) / st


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
    """Drop resting pairs that no longer touch (gap > REST_GAP) or are invalid; keeps order
    (and each pair's flags, column 2)."""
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
        rest[m, 2] = rest[c, 2]
        m += 1
    return m


@njit(cache=True)
def _kinetic(v):
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1]
    return 0.5 * s


@njit(cache=True)
def _rest_rows(xz, wall, rest, n_rest, lx, lz, dt, push=np.inf):
    """Contact rows of the resting pairs: i, j, unit normal (from j to i) and bound b.

    b = min(-h / dt, push) for a surface gap h (the pair may close a gap
    within the step but not overshoot it, and an overlap -h is pushed out
    over the step, at most at ``push``, U0: v keeps the push as a
    separation speed that its inertia carries on, so a deferred rest's
    overlap is pushed out no faster than REST_PUSH). In a ring closed
    through the periodic boundary, which cannot open all its contacts at once, such
    bounds contradict each other; the direct solve (:func:`_lcp_direct`)
    still has a unique solution there, and what it cannot open stays and
    is measured.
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
        pb[c] = min((2.0 - r) / dt, push)
    return pi, pj, pnx, pnz, pb


@njit(cache=True, inline="always")
def _normal_speed(v, i, j, nx, nz):
    """Normal relative velocity (v_i - v_j).n (U0); j <= -2 is a fixed wall sphere."""
    if j >= 0:
        return (v[i, 0] - v[j, 0]) * nx + (v[i, 1] - v[j, 1]) * nz
    return v[i, 0] * nx + v[i, 1] * nz


@njit(cache=True, inline="always")
def _push(v, i, j, nx, nz, dl):
    """Add the contact impulse dl (per sphere mass, U0) along n: v_i += dl n, v_j -= dl n."""
    v[i, 0] += dl * nx
    v[i, 1] += dl * nz
    if j >= 0:
        v[j, 0] -= dl * nx
        v[j, 1] -= dl * nz


@njit(cache=True)
def _components(n, pi, pj, m):
    """Connected clusters of the contact graph: (first, order) with the rows of
    cluster k at order[first[k]:first[k + 1]], rows in their list order."""
    parent = np.arange(n)
    for c in range(m):
        if pj[c] < 0:
            continue
        a = pi[c]
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        b = pj[c]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a != b:
            parent[max(a, b)] = min(a, b)
    root = np.empty(m, np.int64)
    for c in range(m):
        a = pi[c]
        while parent[a] != a:
            a = parent[a]
        root[c] = a
    label = np.full(n, -1, np.int64)
    k = 0
    comp = np.empty(m, np.int64)
    for c in range(m):
        if label[root[c]] < 0:
            label[root[c]] = k
            k += 1
        comp[c] = label[root[c]]
    first = np.zeros(k + 1, np.int64)
    for c in range(m):
        first[comp[c] + 1] += 1
    for q in range(k):
        first[q + 1] += first[q]
    fill = first[:k].copy()
    order = np.empty(m, np.int64)
    for c in range(m):
        order[fill[comp[c]]] = c
        fill[comp[c]] += 1
    return first, order


@njit(cache=True)
def _lcp_pgs(v, rows, pi, pj, pnx, pnz, pb, lam, tol, max_sweeps):
    """Projected Gauss-Seidel on the contact impulses of one cluster, in place.

    The velocity nearest to v (kinetic-energy metric) with u_c = (v_i -
    v_j).n_c >= b_c on every row is v + J^T lambda, where lambda >= 0 solves
    the linear complementarity problem w = A lambda + q >= 0, lambda.w = 0,
    A = J J^T (the Delassus operator of equal masses), q = J v - b (Moreau
    1988; Jean 1999, Comput. Methods Appl. Mech. Eng. 177, 235). Each row
    update is lambda_c <- max(0, lambda_c - w_c / A_cc). Returns True when
    a sweep ends with every row within ``tol`` (U0): w_c >= -tol and, where
    lambda_c > 0, w_c <= tol.
    """
    for _ in range(max_sweeps):
        worst = 0.0
        for q in range(rows.shape[0]):
            c = rows[q]
            i = pi[c]
            j = pj[c]
            w = _normal_speed(v, i, j, pnx[c], pnz[c]) - pb[c]
            worst = max(worst, -w)
            if lam[c] > 0.0 and w > worst:
                worst = w
            new = max(0.0, lam[c] - w / (2.0 if j >= 0 else 1.0))
            _push(v, i, j, pnx[c], pnz[c], new - lam[c])
            lam[c] = new
        if worst <= tol:
            return True
    return False


@njit(cache=True)
def _sphere_rows(rows, pi, pj, n):
    """The rows of each sphere: (start, of) with the positions q (in ``rows``)
    of sphere i's rows at of[start[i]:start[i + 1]]."""
    mc = rows.shape[0]
    cnt = np.zeros(n + 1, np.int64)
    for q in range(mc):
        c = rows[q]
        cnt[pi[c] + 1] += 1
        if pj[c] >= 0:
            cnt[pj[c] + 1] += 1
    for i in range(n):
        cnt[i + 1] += cnt[i]
    fill = cnt[:n].copy()
    of = np.empty(cnt[n], np.int64)
    for q in range(mc):
        c = rows[q]
        of[fill[pi[c]]] = q
        fill[pi[c]] += 1
        if pj[c] >= 0:
            of[fill[pj[c]]] = q
            fill[pj[c]] += 1
    return cnt, of


@njit(cache=True)
def _bfs_rows(rows, pi, pj, n):
    """Rows of one cluster in reverse Cuthill-McKee order (rows sharing a sphere adjacent).

    Breadth-first from a pseudo-peripheral row (the last one reached from
    a row of least degree; Cuthill & McKee 1969, George & Liu 1981): a
    cluster in the narrow pipe is nearly one-dimensional, and in this order
    its Delassus matrix is banded, so the envelope Cholesky factorisation
    (:func:`_envelope_cholesky`) costs about k b^2 instead of k^3 / 3.
    """
    mc = rows.shape[0]
    cnt, of = _sphere_rows(rows, pi, pj, n)
    order = np.empty(mc, np.int64)
    seen = np.zeros(mc, np.bool_)
    start = 0
    best = 1 << 30
    for q in range(mc):
        c = rows[q]
        deg = cnt[pi[c] + 1] - cnt[pi[c]] + (cnt[pj[c] + 1] - cnt[pj[c]] if pj[c] >= 0 else 0)
        if deg < best:
            best = deg
            start = q
    for sweep in range(2):
        seen[:] = False
        head = 0
        tail = 1
        order[0] = start
        seen[start] = True
        done = 0
        while done < mc:
            if head == tail:  # (a cluster is connected; kept for safety)
                for q in range(mc):
                    if not seen[q]:
                        order[tail] = q
                        seen[q] = True
                        tail += 1
                        break
            q = order[head]
            head += 1
            done += 1
            c = rows[q]
            for sph in (pi[c], pj[c]):
                if sph < 0:
                    continue
                for t in range(cnt[sph], cnt[sph + 1]):
                    r = of[t]
                    if not seen[r]:
                        seen[r] = True
                        order[tail] = r
                        tail += 1
        start = order[mc - 1]
    out = np.empty(mc, np.int64)
    for q in range(mc):
        out[q] = rows[order[mc - 1 - q]]
    return out


@njit(cache=True)
def _envelope_cholesky(a, k, first):
    """Cholesky factor of a[:k, :k] in place, within its envelope.

    ``first[r]`` is the first non-zero column of row r (the envelope, which
    the factor keeps). Returns False when a is not positive definite.
    """
    for r in range(k):
        f = first[r]
        for c in range(f, r):
            s = a[r, c]
            for p in range(max(f, first[c]), c):
                s -= a[r, p] * a[c, p]
            a[r, c] = s / a[c, c]
        s = a[r, r]
        for p in range(f, r):
            s -= a[r, p] * a[r, p]
        if s <= 0.0:
            return False
        a[r, r] = math.sqrt(s)
    return True


@njit(cache=True)
def _envelope_solve(a, rhs, k, first):
    """rhs[:k] <- (L L^T)^-1 rhs[:k] with the factor of :func:`_envelope_cholesky`."""
    for r in range(k):
        s = rhs[r]
        for p in range(first[r], r):
            s -= a[r, p] * rhs[p]
        rhs[r] = s / a[r, r]
    for r in range(k - 1, -1, -1):
        rhs[r] /= a[r, r]
        x = rhs[r]
        for p in range(first[r], r):
            rhs[p] -= a[r, p] * x


@njit(cache=True)
def _delassus_rows(rows, pi, pj, pnx, pnz, start, of):
    """The Delassus matrix A = J J^T of a cluster's rows in sparse rows.

    Row p (``rows[p]``, with the sphere lists ``start``/``of`` of
    :func:`_sphere_rows`) has its off-diagonal entries at
    ``nb[nb_ptr[p]:nb_ptr[p + 1]]`` (columns) and ``nbv`` (values): the rows
    that share a sphere with it, n_p.n_r with the sign of the shared sphere;
    ``diag[p]`` is 2 (1 against a fixed wall sphere). A is zero elsewhere,
    so every pass over it costs its non-zeros, not mc^2.

    Returns
    -------
    nb_ptr : (mc + 1,) int64; nb : int64; nbv : float; diag : (mc,) float
    """
    mc = rows.shape[0]
    nb_ptr = np.zeros(mc + 1, np.int64)
    for p in range(mc):
        c = rows[p]
        cnt = 0
        for sph in (pi[c], pj[c]):
            if sph >= 0:
                cnt += start[sph + 1] - start[sph] - 1
        nb_ptr[p + 1] = nb_ptr[p] + cnt
    nb = np.empty(nb_ptr[mc], np.int64)
    nbv = np.empty(nb_ptr[mc])
    diag = np.empty(mc)
    for p in range(mc):
        c = rows[p]
        diag[p] = 2.0 if pj[c] >= 0 else 1.0
        t_ = nb_ptr[p]
        for sph in (pi[c], pj[c]):
            if sph < 0:
                continue
            for t in range(start[sph], start[sph + 1]):
                r = of[t]
                if r == p:
                    continue
                d = rows[r]
                s = 0.0
                ndot = pnx[c] * pnx[d] + pnz[c] * pnz[d]
                if pi[c] == pi[d]:
                    s += ndot
                if pj[c] >= 0 and pj[c] == pj[d]:
                    s += ndot
                if pj[d] >= 0 and pi[c] == pj[d]:
                    s -= ndot
                if pj[c] >= 0 and pj[c] == pi[d]:
                    s -= ndot
                # a row reached through both of its spheres (the same pair
                # twice) carries half the entry each time
                both = (pi[d] == pi[c] or pi[d] == pj[c]) and pj[d] >= 0 and \
                    (pj[d] == pi[c] or pj[d] == pj[c])
                nb[t_] = r
                nbv[t_] = 0.5 * s if both else s
                t_ += 1
    return nb_ptr, nb, nbv, diag


@njit(cache=True)
def _free_factor(free, nb_ptr, nb, nbv, diag, eps, sub, idx, pos, env):
    """Envelope Cholesky factor of M_FF, M = A + eps I, on the rows with ``free`` set.

    A is given in sparse rows (off-diagonal entries ``nb``/``nbv`` from
    ``nb_ptr``, diagonal ``diag``); the free rows, in order, go to
    ``idx[:k]`` (``pos`` maps a row to its place, -1 if not free), the
    factor to ``sub[:k, :k]`` within its envelope ``env`` (the envelope
    Cholesky reads nothing else, so only that part is written). Returns k,
    or -1 when M_FF is not positive definite.
    """
    mc = free.shape[0]
    k = 0
    for p in range(mc):
        pos[p] = -1
        if free[p]:
            idx[k] = p
            pos[p] = k
            k += 1
    for a_ in range(k):
        p = idx[a_]
        e = a_
        for t in range(nb_ptr[p], nb_ptr[p + 1]):
            q = pos[nb[t]]
            if 0 <= q < e:
                e = q
        env[a_] = e
        for b_ in range(e, a_):
            sub[a_, b_] = 0.0
        sub[a_, a_] = diag[p] + eps
        for t in range(nb_ptr[p], nb_ptr[p + 1]):
            q = pos[nb[t]]
            if 0 <= q < a_:
                sub[a_, q] += nbv[t]
    if not _envelope_cholesky(sub, k, env):
        return -1
    return k


@njit(cache=True)
def _sparse_mv(x, nb_ptr, nb, nbv, diag, eps, out):
    """out = (A + eps I) x with A in the sparse rows of :func:`_free_factor`."""
    for p in range(x.shape[0]):
        s = (diag[p] + eps) * x[p]
        for t in range(nb_ptr[p], nb_ptr[p + 1]):
            s += nbv[t] * x[nb[t]]
        out[p] = s


@njit(cache=True)
def _newton_point(x, free, idx, d, k, a, nb_ptr, nb, nbv, diag, eps, q, mx, out):
    """out = x + a d on the free rows (``idx[:k]``), projected onto >= 0, the held rows
    (x <= 1e-12) at 0; returns the objective 1/2 out.M out + q.out (mx: work)."""
    for p in range(x.shape[0]):
        out[p] = x[p] if free[p] else 0.0
    for a_ in range(k):
        p = idx[a_]
        out[p] = max(0.0, x[p] + a * d[a_])
    _sparse_mv(out, nb_ptr, nb, nbv, diag, eps, mx)
    f = 0.0
    for p in range(x.shape[0]):
        f += out[p] * (0.5 * mx[p] + q[p])
    return f


@njit(cache=True)
def _lcp_newton(q, x, nb_ptr, nb, nbv, diag, eps, tol, accept, sub, idx, pos, env, rhs, free):
    """Projected Newton on min 1/2 x.M x + q.x, x >= 0 (M = A + eps I), in place.

    Bertsekas (1982, SIAM J. Control Optim. 20, 221): the rows at their
    bound whose gradient pushes outward are held at 0; a Newton step on the
    others (:func:`_free_factor`), projected onto x >= 0 and shortened by
    Armijo backtracking, so the objective falls at every step. Returns True
    when the LCP's conditions hold within ``tol`` (w = M x + q >= -tol, and
    |w| <= tol where x > 0), or within ``accept`` once the steps stall there
    (the violation not halved in REST_STALL steps: measured in plugs of
    329-334 contacts, degenerate rows held it at 3e-12 to 8e-11 for 180
    steps). Where
    pivoting (:func:`_lcp_direct`) wanders through hundreds of exchanges
    (measured in a plug of 238 contacts, warm start 40-136 rows wrong),
    this ends in 43-82 steps.
    """
    mc = x.shape[0]
    g = np.empty(mc)
    mx = np.empty(mc)
    xn = np.empty(mc)
    w_ = np.empty(mc)
    for p in range(mc):
        x[p] = max(0.0, x[p])
    best = np.inf
    since = 0
    kkt = np.inf
    for _ in range(REST_NEWTON):
        _sparse_mv(x, nb_ptr, nb, nbv, diag, eps, mx)
        kkt = 0.0
        f0 = 0.0
        for p in range(mc):
            g[p] = mx[p] + q[p]
            kkt = max(kkt, abs(g[p]) if x[p] > 0.0 else -g[p])
            f0 += x[p] * (0.5 * mx[p] + q[p])
        if kkt <= tol:
            return True
        if kkt < 0.5 * best:
            best = kkt
            since = 0
        else:
            since += 1
            if since >= REST_STALL and kkt <= accept:
                return True
        hold = min(1e-12, kkt)
        for p in range(mc):
            free[p] = not (x[p] <= hold and g[p] > 0.0)
        k = _free_factor(free, nb_ptr, nb, nbv, diag, eps, sub, idx, pos, env)
        if k < 0:
            return False
        for a_ in range(k):
            rhs[a_] = -g[idx[a_]]
        _envelope_solve(sub, rhs, k, env)
        a = 1.0
        f1 = f0
        for _ls in range(50):
            f1 = _newton_point(x, free, idx, rhs, k, a, nb_ptr, nb, nbv, diag, eps, q, mx, xn)
            dec = 0.0
            for p in range(mc):
                dec += g[p] * (xn[p] - x[p])
            if f1 <= f0 + 1e-4 * dec:
                break
            a *= 0.5
        if a < 1e-2:
            # the projection bends the step too much: the feasible part of the
            # Newton step instead, up to the first row that reaches 0 (the
            # objective falls along it, a convex quadratic with its minimum at 1)
            amax = 1.0
            for a_ in range(k):
                d = rhs[a_]
                if d < 0.0:
                    amax = min(amax, x[idx[a_]] / -d)
            fr = _newton_point(x, free, idx, rhs, k, amax, nb_ptr, nb, nbv, diag, eps, q, mx,
                               w_)
            if fr < f1:
                for p in range(mc):
                    xn[p] = w_[p]
        for p in range(mc):
            x[p] = xn[p]
    return kkt <= accept  # the violation before the last step


@njit(cache=True)
def _lcp_direct(v, rows, pi, pj, pnx, pnz, pb, lam, tol, flags, bit, guess=0):
    """Exact solve of one cluster's contact LCP (see :func:`_lcp_pgs`), in place.

    Block principal pivoting (Judice & Pires 1994, Comput. Oper. Res. 21,
    587; the rule of Kim & Park 2011, SIAM J. Sci. Comput. 33, 3261): guess
    the rows that push (lambda > 0), solve A_FF lambda_F = -q_F on them by a
    Cholesky factorisation, exchange every row whose lambda < 0 or
    whose w < 0, and after three exchanges that do not shrink the
    infeasible set exchange only the last such row (finite termination for
    a P-matrix). A itself is singular: closed rings of spheres (3 abreast
    through the periodic x boundary) and the redundant contacts of a dense
    plug (a measured plug: 238 contacts on 84 spheres, 74 zero
    eigenvalues) leave it rank-deficient, and nearly closed rings need
    impulses of order (residual)/(angle^2), which projected Gauss-Seidel
    does not reach. Each pivoting solve is therefore a proximal step
    (Rockafellar 1976, SIAM J. Control Optim. 14, 877): lambda_k+1 solves
    the LCP of A + REST_REG I and q - REST_REG lambda_k, which is
    positive definite and well conditioned, and the steps, each started
    from the last one's rows, converge to a solution of the original LCP
    where one exists (at most REST_PROX steps, until every u_c >= b_c -
    tol / 1000). A shift of 1e-12 without the steps (the former rule) left
    the pivoting to round-off in that plug: no end in 2000 exchanges,
    where the shift of 1e-6 needs 2 steps and 6-21 exchanges. The first
    guess is the rows with bit ``bit`` or any bit of the mask ``guess`` set
    in ``flags`` (the last solutions' pushing rows, kept with the resting
    pairs), or those that approach when none is set; the rows that push at
    the end are written back under bit ``bit``. Starts from v with lambda's
    pushes removed. The rows are taken in reverse Cuthill-McKee order
    (:func:`_bfs_rows`).

    Returns
    -------
    int
        1 solved, every u_c >= b_c - tol; 2 a proximal solution is applied
        but leaves some u_c below b_c - tol (a nearly infeasible ring);
        0 no proximal solution (v then has no pushes from this solve).
    """
    mc = rows.shape[0]
    guess |= 1 << bit
    rows = _bfs_rows(rows, pi, pj, v.shape[0])
    # the unconstrained velocities of the cluster, and the Delassus matrix
    for q in range(mc):
        c = rows[q]
        _push(v, pi[c], pj[c], pnx[c], pnz[c], -lam[c])
        lam[c] = 0.0
    start, of = _sphere_rows(rows, pi, pj, v.shape[0])
    qv = np.empty(mc)
    for p in range(mc):
        c = rows[p]
        qv[p] = _normal_speed(v, pi[c], pj[c], pnx[c], pnz[c]) - pb[c]
    nb_ptr, nb, nbv, diag = _delassus_rows(rows, pi, pj, pnx, pnz, start, of)
    active = np.empty(mc, np.bool_)
    warm = False
    for p in range(mc):
        active[p] = (flags[rows[p]] & guess) != 0
        warm = warm or active[p]
    if not warm:
        for p in range(mc):
            active[p] = qv[p] < 0.0
    x = np.zeros(mc)
    xprev = np.zeros(mc)
    qs = np.empty(mc)
    w = np.empty(mc)
    sub = np.empty((mc, mc))
    rhs = np.empty(mc)
    idx = np.empty(mc, np.int64)
    pos = np.empty(mc, np.int64)
    env = np.empty(mc, np.int64)
    ok = False
    solved_once = False
    eps = REST_REG
    last_worst = np.inf
    for _outer in range(REST_PROX):
        # the proximal step: min 1/2 l.A l + q.l + eps / 2 |l - l_prev|^2
        for p in range(mc):
            qs[p] = qv[p] - eps * xprev[p]
        best_bad = mc + 1
        chances = 3
        solved = False
        for _ in range(REST_PIVOTS):
            k = _free_factor(active, nb_ptr, nb, nbv, diag, eps, sub, idx, pos, env)
            if k < 0:
                break
            for a_ in range(k):
                rhs[a_] = -qs[idx[a_]]
            _envelope_solve(sub, rhs, k, env)
            x[:] = 0.0
            for a_ in range(k):
                x[idx[a_]] = rhs[a_]
            bad = 0
            last = -1
            # round-off of the solve: a degenerate row (x = w = 0) must not flip forever
            xtol = 1e-14 * max(1.0, np.abs(x).max())
            wtol = 1e-3 * tol
            for p in range(mc):
                s = qs[p] + (diag[p] + eps) * x[p]
                for t in range(nb_ptr[p], nb_ptr[p + 1]):
                    s += nbv[t] * x[nb[t]]
                w[p] = s
                if (active[p] and x[p] < -xtol) or (not active[p] and s < -wtol):
                    bad += 1
                    last = p
            if bad == 0:
                solved = True
                break
            if bad < best_bad:
                best_bad = bad
                chances = 3
                flip_all = True
            elif chances > 0:
                chances -= 1
                flip_all = True
            else:
                flip_all = False
            for p in range(mc):
                wrong = (active[p] and x[p] < -xtol) or (not active[p] and w[p] < -wtol)
                if wrong and (flip_all or p == last):
                    active[p] = not active[p]
        if not solved and eps < REST_REG:
            # a shrunk shift: the cluster is nearly infeasible (a ring it cannot
            # open, worst stuck at ~3e-8 U0), and Newton on A + eps I as badly
            # conditioned runs out of steps; the last proximal solution serves
            break
        if not solved:
            # pivoting wanders where many rows change at once: projected
            # Newton from the last proximal solution (monotone in the objective)
            for p in range(mc):
                x[p] = xprev[p]
            solved = _lcp_newton(qs, x, nb_ptr, nb, nbv, diag, eps, 1e-3 * tol, tol, sub,
                                 idx, pos, env, rhs, active)
            if not solved:
                break
            _sparse_mv(x, nb_ptr, nb, nbv, diag, eps, w)
            for p in range(mc):
                w[p] += qs[p]
                active[p] = x[p] > 0.0
        solved_once = True
        # the original rows: b_c - u_c = -(A x + q)_c = -(w - eps (x - x_prev))_c
        worst = 0.0
        for p in range(mc):
            worst = max(worst, eps * (x[p] - xprev[p]) - w[p])
            xprev[p] = x[p]
        if worst <= 1e-3 * tol or (worst <= tol and worst > 0.1 * last_worst):
            # done, or within tol and converging slowly (a step gains less
            # than 10x): the rest of the way to tol / 1000 is not worth its steps
            ok = True
            break
        if worst > tol and worst > 0.1 * last_worst:
            # slow steps: a direction of A near zero (a nearly closed ring) is
            # reached at rate eps / (mu + eps); a smaller shift takes it
            eps = max(REST_REG_MIN, 0.01 * eps)
        last_worst = worst
    # the last proximal solution (x itself is unfinished when a solve broke off)
    for p in range(mc):
        x[p] = xprev[p]
    ok = ok or solved_once
    if not ok:
        x[:] = 0.0  # leave the cluster to projected Gauss-Seidel
    for q in range(mc):
        c = rows[q]
        lam[c] = max(0.0, x[q])
        _push(v, pi[c], pj[c], pnx[c], pnz[c], lam[c])
        # the next solve starts where this one ended (its solution, or the
        # last guess of an unfinished one, which then goes on from there)
        if (lam[c] > 0.0) if ok else active[q]:
            flags[c] |= 1 << bit
        else:
            flags[c] &= ~(1 << bit)
    if not ok:
        return 0
    for q in range(mc):
        c = rows[q]
        if pb[c] - _normal_speed(v, pi[c], pj[c], pnx[c], pnz[c]) > tol:
            return 2
    return 1


@njit(cache=True, inline="always")
def _holds(rows, pi, pj, sa, sb):
    """Whether a cluster's rows touch sphere ``sa`` or ``sb`` (every cluster when sa < 0)."""
    if sa < 0:
        return True
    for c in rows:
        if pi[c] == sa or pi[c] == sb or pj[c] == sa or pj[c] == sb:
            return True
    return False


@njit(cache=True)
def _project_rest(v, pi, pj, pnx, pnz, pb, m, first, order, flags, bit, sa, sb, guess=0):
    """Hold every resting cluster's contacts on v (:func:`_lcp_pgs`, then
    :func:`_lcp_direct` where Gauss-Seidel does not converge in REST_SWEEPS).

    ``flags`` (one int per row, kept with the resting pairs): bit ``bit``
    marks the rows that pushed in the last direct solve (its first guess,
    together with the rows of any bit in the mask ``guess``), bit REST_HARD
    a cluster that needed the direct solve, which then goes to it at once.
    Gauss-Seidel finishes a direct solve only where that found no proximal
    solution at all. With ``sa`` >= 0 only the clusters holding sphere
    ``sa`` or ``sb`` are projected (after an impulse on those two, the
    others are unchanged).

    Returns (kinetic energy removed per sphere mass (U0^2), the largest
    violation max(b_c - u_c) left (U0), clusters solved directly).
    """
    ke = _kinetic(v)
    lam = np.zeros(m)
    direct = 0
    worst = 0.0
    for k in range(first.shape[0] - 1):
        rows = order[first[k]:first[k + 1]]
        if not _holds(rows, pi, pj, sa, sb):
            continue
        known_hard = False
        for c in rows:
            if ((flags[c] >> REST_HARD) & 1) == 1:
                known_hard = True
        if known_hard or not _lcp_pgs(v, rows, pi, pj, pnx, pnz, pb, lam, REST_TOL,
                                      REST_SWEEPS):
            direct += 1
            warm = False
            for c in rows:
                warm = warm or ((flags[c] >> bit) & 1) == 1
            for c in rows:
                flags[c] |= 1 << REST_HARD
                if not warm and lam[c] > 0.0:
                    flags[c] |= 1 << bit  # Gauss-Seidel's pushing rows: the first guess
            if _lcp_direct(v, rows, pi, pj, pnx, pnz, pb, lam, REST_TOL, flags, bit,
                           guess) == 0:
                # no proximal solution at all; where there is one but it is left
                # above tol (a nearly infeasible ring), Gauss-Seidel from it only
                # raised the violation (median 7.6e-10 -> 1.5e-9 U0 over the 66
                # such solves of 777 replayed from the N = 120 pipe's plug)
                _lcp_pgs(v, rows, pi, pj, pnx, pnz, pb, lam, REST_TOL, REST_SWEEPS)
        for c in rows:
            worst = max(worst, pb[c] - _normal_speed(v, pi[c], pj[c], pnx[c], pnz[c]))
    return ke - _kinetic(v), worst, direct


@njit(cache=True)
def _hold_resting(xz, v, vt, vtc, wall, rest, n_rest, lx, lz, dt, rmark, rcount, sa=-1, sb=-1,
                  push=np.inf):
    """Resting constraints on v and on vtc = vt; marks every resting pair.

    Every resting pair's normal relative velocity u is kept >= b
    (:func:`_rest_rows`) by the exact projection of each resting cluster
    (:func:`_project_rest`). Constraining v_t as well makes the relaxation
    St' dv/dt = P v_t - v keep the constraint with the normals held: v(tau)
    is a convex combination of v and P v_t, both of which satisfy it, so
    the exact update of :mod:`sim.integrate` still applies and the gap
    stays >= 0 (tangential sliding only opens a gap between spheres). Every
    resting pair enters ``rmark``, which the event search skips: a resting
    pair is never an event, so a cluster cannot chatter; whatever the
    projection leaves (the largest violation is returned) shows at the end
    of the step as overlap, which is measured and repaired like any other.

    ``push``: the largest push-out speed of an overlap, U0 (:func:`_rest_rows`).

    ``sa``, ``sb``: as in :func:`_project_rest`, on v and on vtc, which
    is reset to vt on those clusters' spheres only (a new
    resting pair changes its own cluster, whose projection the other
    clusters do not see); the flags of :func:`_project_rest` are column 2
    of ``rest`` (bit 0 for v, bit 1 for v_t). v_t is projected first, and
    its pushing rows join v's first guess: on 777 projections replayed from
    the N = 120 pipe's plug that cut v's factorisations from 21.2 to 18.9 a
    solve and its time by 17 % (the projection is unique, so the result is
    the same to the solver's tolerance).

    Returns (kinetic energy the projection of v removed, per sphere mass,
    U0^2; the largest violation left on v or vtc, U0).
    """
    pi, pj, pnx, pnz, pb = _rest_rows(xz, wall, rest, n_rest, lx, lz, dt, push)
    first, order = _components(xz.shape[0], pi, pj, n_rest)
    flags = rest[:n_rest, 2]
    if sa < 0:
        for i in range(vt.shape[0]):
            vtc[i, 0] = vt[i, 0]
            vtc[i, 1] = vt[i, 1]
    else:
        for k in range(first.shape[0] - 1):
            rows = order[first[k]:first[k + 1]]
            if _holds(rows, pi, pj, sa, sb):
                for c in rows:
                    for s in (pi[c], pj[c]):
                        if s >= 0:
                            vtc[s, 0] = vt[s, 0]
                            vtc[s, 1] = vt[s, 1]
    _, worst_t, _ = _project_rest(vtc, pi, pj, pnx, pnz, pb, n_rest, first, order, flags, 1,
                                  sa, sb)
    # v after v_t: v's first guess is its own last pushing rows and v_t's new ones
    removed, worst, _ = _project_rest(v, pi, pj, pnx, pnz, pb, n_rest, first, order, flags, 0,
                                      sa, sb, 1 << 1)
    worst = max(worst, worst_t)
    rcount[:] = 0
    for c in range(n_rest):
        i = pi[c]
        if rcount[i] < REST_MARKS:
            rmark[i, rcount[i]] = pj[c]
            rcount[i] += 1
    return removed, worst


@njit(cache=True)
def _rests(rmark, rcount, j):
    """Whether sphere j is in a resting pair (a pair is marked under its lower index)."""
    if rcount[j] > 0:
        return True
    for i in range(rcount.shape[0]):
        for q in range(rcount[i]):
            if rmark[i, q] == j:
                return True
    return False


@njit(cache=True)
def _rest_overlap(xz, wall, rest, n_rest, lx, lz):
    """Deepest overlap (units of a, 0 if none) among the resting pairs."""
    depth = 0.0
    for c in range(n_rest):
        i = rest[c, 0]
        j = rest[c, 1]
        if j >= 0:
            dx = minimum_image(xz[i, 0] - xz[j, 0], lx)
            dz = minimum_image(xz[i, 1] - xz[j, 1], lz)
        else:
            dx = minimum_image(xz[i, 0] - wall[-2 - j, 0], lx)
            dz = minimum_image(xz[i, 1] - wall[-2 - j, 1], lz)
        depth = max(depth, 2.0 - math.sqrt(dx * dx + dz * dz))
    return depth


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


@njit(cache=True, inline="always")
def _repair_pair(xz, i, j, lx, lz, rmark, rcount, moved, depth, rest_slop):
    """One pair of :func:`_repair`: (pushed, deepest overlap so far); ``moved`` accumulates."""
    dx = minimum_image(xz[i, 0] - xz[j, 0], lx)
    if abs(dx) >= 2.0:
        return False, depth
    dz = minimum_image(xz[i, 1] - xz[j, 1], lz)
    if abs(dz) >= 2.0:
        return False, depth
    r = math.sqrt(dx * dx + dz * dz)
    if r < 2.0 and r > 0.0:
        depth = max(depth, 2.0 - r)
    slop = rest_slop if rcount[i] > 0 and _is_resting(rmark, rcount, i, j) else REPAIR_DEPTH
    if r < 2.0 - slop and r > 0.0:
        push = 0.5 * (2.0 - r)
        xz[i, 0] += push * dx / r
        xz[i, 1] += push * dz / r
        xz[j, 0] -= push * dx / r
        xz[j, 1] -= push * dz / r
        moved[i] += push
        moved[j] += push
        return True, depth
    return False, depth


@njit(cache=True, inline="always")
def _repair_wall(xz, wall, i, k, lx, lz, rmark, rcount, moved, depth, rest_slop):
    """One mobile-wall pair of :func:`_repair`, as :func:`_repair_pair`."""
    dx = minimum_image(xz[i, 0] - wall[k, 0], lx)
    dz = minimum_image(xz[i, 1] - wall[k, 1], lz)
    r = math.sqrt(dx * dx + dz * dz)
    if r < 2.0 and r > 0.0:
        depth = max(depth, 2.0 - r)
    slop = (rest_slop if rcount[i] > 0 and _is_resting(rmark, rcount, i, -2 - k)
            else REPAIR_DEPTH)
    if r < 2.0 - slop and r > 0.0:
        xz[i, 0] += (2.0 - r) * dx / r
        xz[i, 1] += (2.0 - r) * dz / r
        moved[i] += 2.0 - r
        return True, depth
    return False, depth


@njit(cache=True)
def _repair(xz, wall, lx, lz, rmark, rcount, cells=True, rest_slop=REST_SLOP):
    """:func:`repair_overlaps`, leaving resting pairs (``rmark``) within ``rest_slop`` alone.

    Returns (number of pairs pushed, deepest overlap found, units of a).

    A safety net only, run at the end of a step when the event cap was hit
    or a contact search did not converge (or every step on request): the
    event sweep otherwise keeps every gap >= -1e-12 (deferred rests: >=
    -rest_overlap). The count is reported by the simulation and tested to
    stay zero in the paper runs.

    Pairs are taken in the order of a scan over all pairs (i, then mobile
    j > i, then wall spheres), each pushed apart as it is met. Candidates
    come from a cell list along z with cells 2 + 2 REPAIR_MOVE tall
    (``cells``): the scan acts only on pairs closer than 2 in z, and while
    no sphere has been pushed farther than REPAIR_MOVE in all such a pair
    lies in neighbouring cells of the positions the cells were made from.
    Past that the scan goes on over all pairs, so the result is bitwise
    that of the all-pairs scan (``cells=False``) either way. The all-pairs
    scan took 98 ms at N = 3840 (6 x 2 x 10240), several steps' worth.
    """
    n = xz.shape[0]
    nw = wall.shape[0]
    count = 0
    depth = 0.0
    moved = np.zeros(n)
    nc = 0
    if cells:
        nc = n_z_cells(lz, 2.0 + 2.0 * REPAIR_MOVE, 2 * (n + nw) + 8)
    cell, start, order, wstart, worder, buf, wbuf = _cell_lists(xz, wall, lz, nc)
    local = nc > 0
    for i in range(n):
        last = i  # the last j met, in the all-pairs order
        if local:
            m = z_neighbours(cell[i], nc, start, order, i, buf)
            for q in range(m):
                j = buf[q]
                pushed, depth = _repair_pair(xz, i, j, lx, lz, rmark, rcount, moved, depth,
                                             rest_slop)
                last = j
                if pushed:
                    count += 1
                    if moved[i] > REPAIR_MOVE or moved[j] > REPAIR_MOVE:
                        local = False
                        break
        if not local:
            for j in range(last + 1, n):
                pushed, depth = _repair_pair(xz, i, j, lx, lz, rmark, rcount, moved, depth,
                                             rest_slop)
                if pushed:
                    count += 1
        last = -1
        if local and nw > 0:
            m = z_neighbours(cell[i], nc, wstart, worder, -1, wbuf)
            for q in range(m):
                k = wbuf[q]
                pushed, depth = _repair_wall(xz, wall, i, k, lx, lz, rmark, rcount, moved,
                                             depth, rest_slop)
                last = k
                if pushed:
                    count += 1
                    if moved[i] > REPAIR_MOVE:
                        local = False
                        break
        if not local:
            for k in range(last + 1, nw):
                pushed, depth = _repair_wall(xz, wall, i, k, lx, lz, rmark, rcount, moved,
                                             depth, rest_slop)
                if pushed:
                    count += 1
    return count, depth


@njit(cache=True)
def repair_overlaps(xz, wall, lx, lz, cells=True):
    """Push overlapping pairs apart to contact.

    Returns (number of pairs pushed, deepest overlap found, units of a).

    A safety net only, run at the end of a step when the event cap was hit
    or a contact search did not converge (or every step on request): the
    event sweep otherwise keeps every gap >= -1e-12. The count is reported
    by the simulation and tested to stay zero in the paper runs. ``cells``:
    candidates from a cell list along z, bitwise the all-pairs scan
    (:func:`_repair`).
    """
    return _repair(xz, wall, lx, lz, np.empty((xz.shape[0], 1), np.int64),
                   np.zeros(xz.shape[0], np.int64), cells)


@njit(cache=True, nogil=True)
def advance_contacts(xz, v, vt, wall, lx, lz, st, dt, max_events, check, rest_speed, wet,
                     rest, n_rest, stats, rest_overlap=0.0):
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
    rest : (K, 3) int64 array
        Resting pairs (i, j, flags), i < j, j <= -2 for wall sphere -2 - j;
        flags: the pair pushed in the last direct solve of v (bit 0) and of
        v_t (bit 1), its cluster needed that solve (bit 2). Rows [0,
        n_rest) are valid on entry and on exit. K caps their number.
    n_rest : int
    stats : (>= 3,) float array
        Accumulates [0] steps that hit ``max_events``, [1] kinetic energy
        removed by resting (per sphere mass, U0^2), [2] contacts that came
        to rest.
    rest_overlap : float
        Overlap (units of a) a resting contact may make before its cluster
        is projected (deferred rests, module docstring); 0: every rest is
        projected at once. Resting pairs within it are not repaired.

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
    push = REST_PUSH if rest_overlap > 0.0 else np.inf  # deferred overlaps (_rest_rows)
    vtc = vt
    if resting:
        vtc = vt.copy()
        n_rest = _prune_rest(xz, wall, rest, n_rest, lx, lz)
        if n_rest > 0:
            stats[1] += _hold_resting(xz, v, vt, vtc, wall, rest, n_rest, lx, lz, dt, rmark,
                                      rcount, -1, -1, push)[0]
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
            room = n_rest < rest.shape[0] and _partners(rest, n_rest, i) < REST_MARKS
            if (again or e * un < rest_speed) and room:
                rest[n_rest, 0] = i
                rest[n_rest, 1] = j
                rest[n_rest, 2] = 0
                n_rest += 1
                stats[2] += 1
                reach = un * t_left + 0.5 * _curvature(v, vtc, i, j, st) * t_left * t_left
                lo, hi = (j, i) if 0 <= j < i else (i, j)
                if rest_overlap > 0.0 and reach <= rest_overlap and rcount[lo] < REST_MARKS:
                    # deferred: marked so that the search skips it, held from the
                    # next projection of its cluster on
                    rmark[lo, rcount[lo]] = hi
                    rcount[lo] += 1
                else:
                    stats[1] += _hold_resting(xz, v, vt, vtc, wall, rest, n_rest, lx, lz, dt,
                                              rmark, rcount, i, j, push)[0]
            else:
                _resolve_e(xz, v, wall, i, j, lx, lz, e)
                if _rests(rmark, rcount, i) or (j >= 0 and _rests(rmark, rcount, j)):
                    # an impulse on a sphere of a resting cluster must not
                    # drive it into its resting partners either; v_t is held
                    # on the same rows, so the relaxation keeps them
                    stats[1] += _hold_resting(xz, v, vt, vtc, wall, rest, n_rest, lx, lz,
                                              dt, rmark, rcount, i, j, push)[0]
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
    slop = max(REST_SLOP, rest_overlap)
    if n_rest > 0:
        # resting pairs are no events: their overlap is measured here
        rest_depth = _rest_overlap(xz, wall, rest, n_rest, lx, lz)
        if rest_depth > slop:
            check = True
        depth = rest_depth
    if check:
        repairs, depth_all = _repair(xz, wall, lx, lz, rmark, rcount, True, slop)
        depth = max(depth, depth_all)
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
                                         0.0, False, np.zeros((0, 3), np.int64), 0, stats)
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
