"""Many steps in one compiled call, with the GIL released throughout.

:meth:`sim.Simulation.step` runs its loop (module docstring of
:mod:`sim.simulation`) here, in one numba kernel, instead of calling the
parts one by one from Python. The arithmetic is the same, call for call:
the far field from the fast-path table (:func:`sim.mobility.inplane_mobility`,
:func:`sim.mobility.rpy_settling_velocity`), M^-1 and the resistance solve by
LAPACK Cholesky (:func:`sim.linalg.potrf_potri`, :func:`sim.linalg.potrf_potrs`),
the lubrication sum (:func:`sim.resistance.add_lubrication`) and the
event-driven step (:func:`sim.collisions.advance_contacts`), or with
``contact="paper"`` the paper's step (:func:`sim.overlap.advance_paper`), so a
run is bitwise the same on either path (tested).

Why: a thread that steps a simulation beside other Python threads (the
dashboard's server, renderer and analysis) needs the GIL only once per
call here, not a dozen times per step; every re-acquisition can wait up to
the interpreter's switch interval (5 ms) for another thread.
"""

import math

from numba import njit

from .cell import max_displacement
from .collisions import advance_contacts
from .linalg import potrf_potri, potrf_potrs
from .mobility import inplane_mobility, rpy_settling_velocity
from .overlap import advance_paper
from .resistance import add_lubrication

__all__ = ["run_steps", "run_sampled", "HYDRO_NONE", "HYDRO_RPY", "HYDRO_SD", "ERR_MOBILITY",
           "ERR_RESISTANCE"]

HYDRO_NONE, HYDRO_RPY, HYDRO_SD = 0, 1, 2
#: error codes of :func:`run_steps`: which Cholesky factorisation failed
ERR_MOBILITY, ERR_RESISTANCE = 1, 2


@njit(cache=True, nogil=True)
def _terminal(xz, wall, vt_new, xz_all, m, rhs, hydro, table, hx, hz, lx, ly, lz,
              sxx, szz, r_lub, gap_min):
    """Terminal velocities of the mobile spheres into vt_new (N, 2).

    The same sequence as :meth:`sim.hydro.HydroModel.terminal_velocities`
    (table path). Returns (error code, LAPACK info); vt_new is only
    valid when the code is 0.
    """
    nm = xz.shape[0]
    if hydro == HYDRO_NONE:
        for i in range(nm):
            vt_new[i, 0] = 0.0
            vt_new[i, 1] = -1.0
        return 0, 0
    nw = wall.shape[0]
    if hydro == HYDRO_RPY and nw == 0:
        rpy_settling_velocity(xz, table, hx, hz, lx, lz, szz, vt_new)
        return 0, 0
    for i in range(nm):
        xz_all[i, 0] = xz[i, 0]
        xz_all[i, 1] = xz[i, 1]
    for k in range(nw):
        xz_all[nm + k, 0] = wall[k, 0]
        xz_all[nm + k, 1] = wall[k, 1]
    inplane_mobility(xz_all, table, hx, hz, lx, lz, sxx, szz, m)
    info = potrf_potri(m, 2 * (nm + nw))
    if info != 0:
        return ERR_MOBILITY, info
    if hydro == HYDRO_SD:
        add_lubrication(m, xz_all, ly, lx, lz, r_lub, gap_min)
    for i in range(nm):
        rhs[2 * i] = 0.0
        rhs[2 * i + 1] = -1.0
    info = potrf_potrs(m, 2 * nm, rhs)
    if info != 0:
        return ERR_RESISTANCE, info
    for i in range(nm):
        vt_new[i, 0] = rhs[2 * i]
        vt_new[i, 1] = rhs[2 * i + 1]
    return 0, 0


@njit(cache=True, nogil=True)
def run_steps(n_steps, xz, v, vt, xz_vt, wall, work_xz, work_m, work_rhs, work_vt,
              hydro, table, hx, hz, lx, ly, lz, sxx, szz, r_lub, gap_min,
              st, dt, max_events, check, step0, hydro_every, hydro_move, rest_speed, wet,
              rest, paper, overlap_counts, out, rest_overlap=0.0):
    """Advance up to ``n_steps`` steps in place (positions, velocities, v_t).

    Parameters
    ----------
    n_steps : int
    xz, v, vt, xz_vt : (N, 2) float arrays
        Positions (a), velocities (U0), held terminal velocities (U0) and the
        positions at which they were computed; updated in place.
    wall : (M, 2) float array
        Fixed wall spheres.
    work_xz : (N + M, 2), work_m : (2 (N + M), 2 (N + M)), work_rhs : (2 N,),
    work_vt : (N, 2) float arrays
        Scratch space.
    hydro : int
        :data:`HYDRO_NONE`, :data:`HYDRO_RPY` or :data:`HYDRO_SD`.
    table, hx, hz, lx, lz, sxx, szz
        Fast-path table (:attr:`sim.mobility.MobilityTable.args` and its
        self mobilities).
    ly, r_lub, gap_min : float
        Cell width along y, lubrication cut-off and gap floor.
    st, dt : float
        St' and the step, a/U0.
    max_events : int
    check : bool
        Overlap check after every step (see :func:`sim.collisions.advance`).
    step0 : int
        Step count when the call began.
    hydro_every : int
    hydro_move : float
        When to recompute v_t (:class:`sim.SimParams`).
    rest_speed : float
    wet : bool
        Resting threshold and restitution rule (:func:`sim.collisions.advance_contacts`).
    rest_overlap : float
        Overlap (a) a resting contact may make before its projection
        (deferred rests, :func:`sim.collisions.advance_contacts`).
    rest : (K, 3) int64 array
        Resting pairs; the first out[10] rows are valid (read and written).
    paper : bool
        Step contacts the paper's way (:func:`sim.overlap.advance_paper`)
        instead of :func:`sim.collisions.advance_contacts`.
    overlap_counts : (sim.overlap.N_OVERLAP_BINS,) int64 array
        Overlap-depth histogram of the paper's stepping (accumulated).
    out : (11,) float array
        Running totals, kept current after every step (so that they hold
        even if a kernel raises): out[0] steps done (add), out[1] the step
        at which v_t was computed (-1: never; read and written), out[2]
        contact events (add; impulses in the paper's stepping), out[3]
        overlap repairs (add), out[4] deepest overlap (max), out[5] 0, or
        (error code) + 10 * (LAPACK info),
        out[6] samples (:func:`run_sampled`), out[7] steps that hit the
        event cap (add), out[8] kinetic energy removed by resting (add),
        out[9] contacts that came to rest (add), out[10] resting pairs.

    Notes
    -----
    On a failed factorisation the call stops before the step that needed
    it, with v_t unchanged.
    """
    ballistic = math.isinf(st)
    nm = xz.shape[0]
    for k in range(n_steps):
        step = step0 + k
        vt_step = int(out[1])
        if not ballistic and (vt_step < 0 or step - vt_step >= hydro_every
                              or (hydro_move > 0.0
                                  and max_displacement(xz, xz_vt, lx, lz) > hydro_move)):
            code, info = _terminal(xz, wall, work_vt, work_xz, work_m, work_rhs, hydro,
                                   table, hx, hz, lx, ly, lz, sxx, szz, r_lub, gap_min)
            if code != 0:
                out[5] = code + 10.0 * info
                return out
            for i in range(nm):
                vt[i, 0] = work_vt[i, 0]
                vt[i, 1] = work_vt[i, 1]
                xz_vt[i, 0] = xz[i, 0]
                xz_vt[i, 1] = xz[i, 1]
            out[1] = step
        if paper:
            ev, _, depth = advance_paper(xz, v, vt, wall, lx, lz, st, dt, wet, overlap_counts)
            out[0] += 1
            out[2] += ev
            out[4] = max(out[4], depth)
            continue
        ev, rep, depth, n_rest = advance_contacts(xz, v, vt, wall, lx, lz, st, dt, max_events,
                                                  check, rest_speed, wet, rest, int(out[10]),
                                                  out[7:10], rest_overlap)
        out[10] = n_rest
        out[0] += 1
        out[2] += ev
        out[3] += rep
        if depth > out[4]:
            out[4] = depth
    return out


@njit(cache=True, nogil=True)
def run_sampled(n_samples, every, xz, v, vt, xz_vt, wall, work_xz, work_m, work_rhs,
                work_vt, hydro, table, hx, hz, lx, ly, lz, sxx, szz, r_lub, gap_min,
                st, dt, max_events, check, step0, hydro_every, hydro_move, rest_speed, wet,
                rest, paper, overlap_counts, xz_out, v_out, events_out, out, rest_overlap=0.0):
    """:func:`run_steps` in ``n_samples`` chunks of ``every`` steps, sampling after each.

    Parameters
    ----------
    n_samples, every : int
    xz_out, v_out : (n_samples, N, 2) float arrays
        Receive the positions (a) and velocities (U0) after each chunk.
    events_out : (n_samples,) int64 array
        Receives the contact events since the call began, after each chunk.
    out : (11,) float array
        As in :func:`run_steps`, over the whole call, and out[6] the number
        of complete samples taken.

    Other parameters are those of :func:`run_steps`.
    """
    nm = xz.shape[0]
    for s in range(n_samples):
        run_steps(every, xz, v, vt, xz_vt, wall, work_xz, work_m, work_rhs, work_vt,
                  hydro, table, hx, hz, lx, ly, lz, sxx, szz, r_lub, gap_min,
                  st, dt, max_events, check, step0 + int(out[0]), hydro_every,
                  hydro_move, rest_speed, wet, rest, paper, overlap_counts, out, rest_overlap)
        if out[5] != 0.0:
            break
        for i in range(nm):
            xz_out[s, i, 0] = xz[i, 0]
            xz_out[s, i, 1] = xz[i, 1]
            v_out[s, i, 0] = v[i, 0]
            v_out[s, i, 1] = v[i, 1]
        events_out[s] = int(out[2])
        out[6] += 1
    return out
