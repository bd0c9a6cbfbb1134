"""The simulation: parameters -> state -> steps.

A monolayer of N spheres (every centre at y = 0) in a periodic cell, moving
in the x-z plane (the README's "The model"). One step of length dt:

1. terminal velocities v_t (:mod:`sim.hydro`) are recomputed when
   ``hydro_every`` steps have passed since the last update, or (if
   ``hydro_move`` > 0) when a sphere has moved more than ``hydro_move``
   since then; not at St' = inf, where neither gravity nor hydrodynamics
   act;
2. every sphere follows the exact relaxation trajectory with v_t held
   (:mod:`sim.integrate`) while an event-driven sweep resolves contacts
   at the moment they happen (:mod:`sim.collisions`): elastic or wet
   (``restitution``), and at finite St' > 0 pairs pressed together come
   to rest (``rest_speed``); with ``contact="paper"`` instead the paper's
   stepping (:mod:`sim.overlap`): the same relaxation over the whole step
   (forward Euler at St' = 0), then at St' > 0 velocity-only impulses on
   overlapping approaching pairs; overlaps stay and their depth is recorded;
3. the step counter advances, time = step_count * dt.

St' may be changed between steps (``sim.st = value``) without a restart.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .cell import max_displacement
from .collisions import advance_contacts, min_gap
from .hydro import HydroModel
from .linalg import HydroError, check_info
from .overlap import N_OVERLAP_BINS, advance_paper, overlap_median
from .params import SimParams
from .placement import find_overlap, random_placement, wall_positions
from .stepper import (
    ERR_MOBILITY,
    HYDRO_NONE,
    HYDRO_RPY,
    HYDRO_SD,
    run_sampled,
    run_steps,
)

STATE_VERSION = 1


@dataclass(frozen=True)
class SampleBatch:
    """The states after ``k`` consecutive samples (:meth:`Simulation.step_sampled`).

    Attributes
    ----------
    step : (k,) int64 array
        Step count at each sample.
    positions : (k, N, 3) float array
        Centres at each sample, a (as :attr:`Simulation.positions`).
    velocities : (k, N, 3) float array
        Velocities at each sample, U0.
    n_collisions : (k,) int64 array
        Contact events since t = 0 at each sample.
    """

    step: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    n_collisions: np.ndarray

    def __len__(self):
        return len(self.step)


class Simulation:
    """Periodic Stokesian-dynamics pipe flow (Ichiki 1995).

    Parameters
    ----------
    params : SimParams
    positions : (N, 3) float array, optional
        Start from these centres instead of a random placement; wrapped into
        the cell. y must be 0 (monolayer). An overlapping pair is a
        ValueError naming the pair.

    Attributes
    ----------
    params : SimParams
    time : float
        Simulated time, a/U0.
    step_count : int
    n_collisions : int
        Contact events so far.
    n_repairs : int
        Overlaps pushed apart by the end-of-step safety check (0 normally).
    max_overlap : float
        Deepest overlap (units of a) seen at the end of a step: by the
        overlap check, before it pushes spheres apart (``contact="exact"``),
        or at every step end (``contact="paper"``, where overlaps stay).
    overlap_counts : (sim.overlap.N_OVERLAP_BINS,) int64 array
        ``contact="paper"``: histogram of the depth of every overlapping
        pair image at every step end so far, on the bins
        :data:`sim.overlap.OVERLAP_EDGES` (a); zeros with "exact".
    n_event_cap_hits : int
        Steps that reached the cap on contact events (50 N + 1000 per step)
        and finished their motion without events (then the overlap check
        runs). 0 normally; never hidden.
    rest_energy_removed : float
        Kinetic energy removed by resting contacts so far, per sphere mass
        (the drop of 0.5 sum |v|^2 at each resting projection), U0^2.
    n_rest_events : int
        Contacts that came to rest instead of rebounding, so far.
    n_resting : int
        Pairs resting now (read-only).
    check_overlaps : bool
        Run the overlap check after every step (default False: only when
        the contact search says it may find something, see
        :func:`sim.collisions.advance`). Tests turn it on to show that it
        never has anything to repair.
    profile : bool
        Step part by part from Python and accumulate :attr:`timings`
        (default False: the compiled path, see :meth:`step`).
    timings : dict
        Accumulated wall seconds while ``profile`` is set: "mobility",
        "lubrication", "solve", "collisions".
    """

    def __init__(self, params, positions=None):
        if not isinstance(params, SimParams):
            raise TypeError(f"params must be a SimParams, got {type(params).__name__}")
        self._setup(params)
        if positions is None:
            xz = random_placement(params.n, params.box, params.seed, wall=self._wall)
        else:
            xz = self._check_positions(positions)
        self._xz = np.ascontiguousarray(xz, dtype=float)
        self._v = np.zeros((params.n, 2))
        self._vt = np.zeros((params.n, 2))
        self._vt_step = -1  # step at which _vt was computed (-1: never)
        self._xz_vt = self._xz.copy()  # positions at that step
        self._st = params.st
        self.step_count = 0
        self.n_collisions = 0
        self.n_repairs = 0
        self.max_overlap = 0.0
        self.n_event_cap_hits = 0
        self.rest_energy_removed = 0.0
        self.n_rest_events = 0
        self._n_rest = 0
        if math.isinf(self._st):
            # paper run (e): start at the terminal velocities of the initial
            # configuration, then move ballistically
            self._v[:] = self._terminal()

    # -- construction helpers -------------------------------------------------
    def _setup(self, params):
        """What depends on the parameters only: cell, wall, hydrodynamics."""
        self.params = params
        self.check_overlaps = False
        self._box = np.array(params.box, dtype=float)
        self._wall = wall_positions(params.box) if params.wall else np.zeros((0, 2))
        # the pipe path (hydro_method) steps from Python: _kernel_args stays None
        self._hydro = HydroModel(params.box, params.hydro, params.n, tol=params.tol,
                                 spacing=params.table_spacing, r_lub=params.r_lub,
                                 gap_min=params.gap_min, method=params.hydro_method,
                                 n_all=params.n + len(self._wall))
        self.timings = self._hydro.timings
        self.timings["collisions"] = 0.0
        self.profile = False
        h = self._hydro
        self._kernel_args = None
        if h.table is not None or h.hydro == "none":
            # the compiled path (sim.stepper) needs the fast-path table
            if h.table is not None:
                t = h.table
                table_args = (t.table, t.hx, t.hz, t.box[0], t.box[2], t.self_xx, t.self_zz)
            else:
                table_args = (np.zeros((1, 1, 3)), 1.0, 1.0, self._box[0], self._box[2],
                              0.0, 0.0)
            code = {"none": HYDRO_NONE, "rpy": HYDRO_RPY, "sd": HYDRO_SD}[h.hydro]
            tab, hx, hz, tlx, tlz, sxx, szz = table_args
            self._kernel_args = (code, tab, hx, hz, tlx, float(self._box[1]), tlz, sxx, szz,
                                 float(h.r_lub), float(h.gap_min))
        n_all = params.n + len(self._wall)
        self.overlap_counts = np.zeros(N_OVERLAP_BINS, dtype=np.int64)
        self._contact_args = (params.contact == "paper", self.overlap_counts)
        # resting pairs: at most 6 mobile and 2 wall contacts per sphere
        self._rest = np.zeros((4 * params.n + 16, 3), dtype=np.int64)
        self._rest_args = (float(params.rest_speed), params.restitution == "wet", self._rest)
        self._work = (np.zeros((n_all, 2)), np.zeros((2 * n_all, 2 * n_all)),
                      np.zeros(2 * params.n), np.zeros((params.n, 2)))

    def _check_positions(self, positions):
        p = np.asarray(positions, dtype=float)
        n = self.params.n
        if p.shape != (n, 3):
            raise ValueError(f"positions must have shape ({n}, 3) for n = {n}, got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("positions contain NaN or inf")
        if np.any(np.abs(p[:, 1]) > 1e-12):
            raise ValueError("positions must have y = 0 (monolayer: spheres move in the x-z plane)")
        lx, _, lz = self.params.box
        xz = np.column_stack([np.mod(p[:, 0], lx), np.mod(p[:, 2], lz)])
        xz[xz[:, 0] >= lx, 0] -= lx
        xz[xz[:, 1] >= lz, 1] -= lz
        hit = find_overlap(np.vstack([xz, self._wall]), lx, lz)
        if hit is not None:
            i, j, r = hit
            what = f"spheres {i} and {j}" if j < n else f"sphere {i} and wall sphere {j - n}"
            raise ValueError(f"positions overlap: {what} are {r:.6g} apart (< 2, the diameter)")
        return xz

    # -- public state ---------------------------------------------------------
    @property
    def n(self):
        return self.params.n

    @property
    def box(self):
        return self._box.copy()

    @property
    def time(self):
        return self.step_count * self.params.dt

    @property
    def st(self):
        """Effective Stokes number St' used by the next steps."""
        return self._st

    @st.setter
    def st(self, value):
        self.params.replace(st=value)  # validates
        self._st = float(value)

    @property
    def positions(self):
        """(N, 3) centres (y = 0), wrapped into the cell, units of a."""
        out = np.zeros((self.n, 3))
        out[:, 0] = self._xz[:, 0]
        out[:, 2] = self._xz[:, 1]
        return out

    @property
    def velocities(self):
        """(N, 3) velocities, units of U0 (v_y = 0)."""
        out = np.zeros((self.n, 3))
        out[:, 0] = self._v[:, 0]
        out[:, 2] = self._v[:, 1]
        return out

    @property
    def wall_positions(self):
        """(M, 3) centres of the fixed wall spheres (M = 0 without wall)."""
        out = np.zeros((len(self._wall), 3))
        out[:, 0] = self._wall[:, 0]
        out[:, 2] = self._wall[:, 1]
        return out

    def _terminal(self):
        xz_all = self._xz if not len(self._wall) else np.vstack([self._xz, self._wall])
        return self._hydro.terminal_velocities(np.ascontiguousarray(xz_all))

    def terminal_velocities(self):
        """(N, 3) terminal velocities of the current configuration, units of U0."""
        vt = self._terminal()
        out = np.zeros((self.n, 3))
        out[:, 0] = vt[:, 0]
        out[:, 2] = vt[:, 1]
        return out

    def _moved_since_vt(self):
        """Largest displacement (minimum image) since the last v_t update."""
        return float(max_displacement(self._xz, self._xz_vt, self._box[0], self._box[2]))

    @property
    def overlap_median(self):
        """Median depth (a) of the overlapping pair-steps so far, from :attr:`overlap_counts`.

        Within a factor 1.12 (a bin) of the exact median; 0 without overlap
        (:func:`sim.overlap.overlap_median`).
        """
        return overlap_median(self.overlap_counts)

    @property
    def n_resting(self):
        """Pairs resting now (held in contact, see :mod:`sim.collisions`)."""
        return self._n_rest

    def resting_pairs(self):
        """(K, 2) int64 resting pairs (i, j); j <= -2 is wall sphere -2 - j."""
        return self._rest[:self._n_rest, :2].copy()

    def min_gap(self):
        """Smallest surface gap over all pairs (images and wall included)."""
        return float(min_gap(self._xz, self._wall, self._box[0], self._box[2]))

    # -- stepping -------------------------------------------------------------
    def step(self, n=1):
        """Advance ``n`` steps of dt (loop order in the module docstring).

        The steps run in one compiled call (:func:`sim.stepper.run_steps`)
        that holds no GIL; with ``profile`` set, or with the direct Ewald
        far field, they run part by part from Python and :attr:`timings`
        accumulates. Both paths give bitwise the same run.

        Raises
        ------
        sim.linalg.HydroError
            A mobility or resistance matrix is not positive definite; the
            state is that of the steps done before it.
        """
        n = int(n)
        if n <= 0:
            return self
        if self.profile or self._kernel_args is None:
            return self._step_profiled(n)
        p = self.params
        out = self._kernel_out()
        try:
            run_steps(n, self._xz, self._v, self._vt, self._xz_vt, self._wall, *self._work,
                      *self._kernel_args, self._st, p.dt, self.max_events,
                      self.check_overlaps, self.step_count, p.hydro_every, p.hydro_move,
                      *self._rest_args, *self._contact_args, out, p.rest_overlap)
        finally:
            self._account(out)
        self._raise_kernel_error(out)
        return self

    @property
    def max_events(self):
        """Cap on contact events in one step (50 N + 1000)."""
        return 50 * self.params.n + 1000

    def _kernel_out(self):
        """A fresh totals array for a compiled call (see sim.stepper.run_steps)."""
        out = np.zeros(11)
        out[1] = self._vt_step
        out[10] = self._n_rest
        return out

    def _account(self, out):
        """Counters from a compiled call's running totals."""
        self.step_count += int(out[0])
        self._vt_step = int(out[1])
        self.n_collisions += int(out[2])
        self.n_repairs += int(out[3])
        if out[4] > self.max_overlap:
            self.max_overlap = float(out[4])
        self.n_event_cap_hits += int(out[7])
        self.rest_energy_removed += float(out[8])
        self.n_rest_events += int(out[9])
        self._n_rest = int(out[10])

    @staticmethod
    def _raise_kernel_error(out):
        if out[5] != 0.0:
            code, info = int(out[5]) % 10, int(out[5]) // 10
            check_info(info, "the mobility matrix" if code == ERR_MOBILITY
                       else "the resistance matrix")

    def step_sampled(self, n_samples, every):
        """Advance ``n_samples`` chunks of ``every`` steps, sampling after each.

        The same steps as ``step(every)`` called ``n_samples`` times (bitwise),
        in one compiled call: a recorder of observables needs no Python work
        per sample.

        Parameters
        ----------
        n_samples, every : int
            Number of samples and steps per sample (both >= 1).

        Returns
        -------
        SampleBatch
            The ``k = n_samples`` states.

        Raises
        ------
        sim.linalg.HydroError
            As :meth:`step`; the samples taken before the failure are in
            the exception's ``samples`` attribute (a SampleBatch, k smaller).
        """
        n_samples, every = int(n_samples), int(every)
        if n_samples < 1 or every < 1:
            raise ValueError(f"n_samples and every must be >= 1, got {n_samples}, {every}")
        n = self.params.n
        xz = np.empty((n_samples, n, 2))
        v = np.empty((n_samples, n, 2))
        ev = np.zeros(n_samples, dtype=np.int64)
        step0, ncoll0 = self.step_count, self.n_collisions
        k = 0
        try:
            if self.profile or self._kernel_args is None:
                for k in range(n_samples):
                    self.step(every)
                    xz[k] = self._xz
                    v[k] = self._v
                    ev[k] = self.n_collisions - ncoll0
                k = n_samples
            else:
                p = self.params
                out = self._kernel_out()
                try:
                    run_sampled(n_samples, every, self._xz, self._v, self._vt, self._xz_vt,
                                self._wall, *self._work, *self._kernel_args, self._st, p.dt,
                                self.max_events, self.check_overlaps, self.step_count,
                                p.hydro_every, p.hydro_move, *self._rest_args,
                                *self._contact_args, xz, v, ev, out, p.rest_overlap)
                finally:
                    self._account(out)
                    k = int(out[6])
                self._raise_kernel_error(out)
        except HydroError as exc:
            exc.samples = self._sample_batch(k, every, step0, ncoll0, xz, v, ev)
            raise
        return self._sample_batch(k, every, step0, ncoll0, xz, v, ev)

    def current_sample(self):
        """The present state as a one-row :meth:`step_sampled` result."""
        return SampleBatch(step=np.array([self.step_count], dtype=np.int64),
                           positions=self.positions[None], velocities=self.velocities[None],
                           n_collisions=np.array([self.n_collisions], dtype=np.int64))

    @staticmethod
    def _sample_batch(k, every, step0, ncoll0, xz, v, ev):
        pos = np.zeros((k, xz.shape[1], 3))
        vel = np.zeros((k, xz.shape[1], 3))
        pos[:, :, 0], pos[:, :, 2] = xz[:k, :, 0], xz[:k, :, 1]
        vel[:, :, 0], vel[:, :, 2] = v[:k, :, 0], v[:k, :, 1]
        return SampleBatch(step=step0 + every * np.arange(1, k + 1, dtype=np.int64),
                           positions=pos, velocities=vel, n_collisions=ncoll0 + ev[:k])

    def _step_profiled(self, n):
        """:meth:`step` part by part from Python, with timings."""
        p = self.params
        lx, lz = self._box[0], self._box[2]
        max_events = self.max_events
        tm = self.timings
        rest_speed, wet, rest = self._rest_args
        stats = np.zeros(3)
        ballistic = math.isinf(self._st)
        for _ in range(n):
            if not ballistic and (self._vt_step < 0
                                  or self.step_count - self._vt_step >= p.hydro_every
                                  or (p.hydro_move > 0.0 and self._moved_since_vt() > p.hydro_move)):
                self._vt[:] = self._terminal()
                self._vt_step = self.step_count
                self._xz_vt[:] = self._xz
            t0 = time.perf_counter()
            if self._contact_args[0]:
                ev, _, depth = advance_paper(self._xz, self._v, self._vt, self._wall, lx, lz,
                                             self._st, p.dt, wet, self.overlap_counts)
                self.max_overlap = max(self.max_overlap, depth)
                tm["collisions"] += time.perf_counter() - t0
                self.n_collisions += ev
                self.step_count += 1
                continue
            stats[:] = 0.0
            ev, rep, depth, self._n_rest = advance_contacts(
                self._xz, self._v, self._vt, self._wall, lx, lz, self._st, p.dt, max_events,
                self.check_overlaps, rest_speed, wet, rest, self._n_rest, stats,
                p.rest_overlap)
            self.n_event_cap_hits += int(stats[0])
            self.rest_energy_removed += float(stats[1])
            self.n_rest_events += int(stats[2])
            if depth > self.max_overlap:
                self.max_overlap = depth
            tm["collisions"] += time.perf_counter() - t0
            self.n_collisions += ev
            self.n_repairs += rep
            self.step_count += 1
        return self

    def run(self, t_end, callback=None):
        """Step until ``time >= t_end`` (within 1e-9 of a step).

        ``callback(sim)``, if given, is called after every step.
        """
        t_end = float(t_end)
        if not math.isfinite(t_end):
            raise ValueError(f"t_end must be finite, got {t_end!r}")
        n_target = int(math.ceil(t_end / self.params.dt - 1e-9))
        if callback is None:
            return self.step(max(0, n_target - self.step_count))
        while self.step_count < n_target:
            self.step(1)
            callback(self)
        return self

    # -- checkpoints ----------------------------------------------------------
    def get_state(self):
        """Everything needed to continue bitwise identically, as plain values."""
        return {
            "state_version": STATE_VERSION,
            "xz": self._xz.copy(),
            "v": self._v.copy(),
            "vt": self._vt.copy(),
            "vt_step": int(self._vt_step),
            "xz_vt": self._xz_vt.copy(),
            "st": float(self._st),
            "step_count": int(self.step_count),
            "n_collisions": int(self.n_collisions),
            "n_repairs": int(self.n_repairs),
            "max_overlap": float(self.max_overlap),
            "rest": self._rest[:self._n_rest].copy(),
            "n_event_cap_hits": int(self.n_event_cap_hits),
            "rest_energy_removed": float(self.rest_energy_removed),
            "n_rest_events": int(self.n_rest_events),
            "overlap_counts": self.overlap_counts.copy(),
        }

    @classmethod
    def from_state(cls, params, state):
        """A Simulation continuing exactly from :meth:`get_state` output."""
        if int(state.get("state_version", -1)) != STATE_VERSION:
            raise ValueError(f"unsupported simulation state version {state.get('state_version')!r}")
        xz = np.asarray(state["xz"], dtype=float)
        if xz.shape != (params.n, 2):
            raise ValueError(f"state holds {xz.shape[0]} spheres, params.n = {params.n}")
        self = cls.__new__(cls)
        self._setup(params)
        self._xz = np.ascontiguousarray(xz.copy())
        self._v = np.ascontiguousarray(np.asarray(state["v"], dtype=float).copy())
        self._vt = np.ascontiguousarray(np.asarray(state["vt"], dtype=float).copy())
        self._vt_step = int(state["vt_step"])
        self._xz_vt = np.ascontiguousarray(np.asarray(state["xz_vt"], dtype=float).copy())
        self._st = float(state["st"])
        self.step_count = int(state["step_count"])
        self.n_collisions = int(state["n_collisions"])
        self.n_repairs = int(state["n_repairs"])
        self.max_overlap = float(state.get("max_overlap", 0.0))
        # states saved before resting existed have none of these
        rest = np.asarray(state.get("rest", np.zeros((0, 3))), dtype=np.int64)
        if rest.size and rest.ndim == 2 and rest.shape[1] == 2:
            # a state saved before the pairs kept their solver flags: none set
            rest = np.column_stack([rest, np.zeros(len(rest), np.int64)])
        rest = rest.reshape(-1, 3)
        if len(rest) > len(self._rest):
            raise ValueError(f"state holds {len(rest)} resting pairs, more than the "
                             f"{len(self._rest)} N = {params.n} allows")
        self._rest[:len(rest)] = rest
        self._n_rest = len(rest)
        self.n_event_cap_hits = int(state.get("n_event_cap_hits", 0))
        self.rest_energy_removed = float(state.get("rest_energy_removed", 0.0))
        self.n_rest_events = int(state.get("n_rest_events", 0))
        if "overlap_counts" in state:  # states saved before the paper's stepping have none
            counts = np.asarray(state["overlap_counts"], dtype=np.int64).reshape(-1)
            if counts.shape != self.overlap_counts.shape:
                raise ValueError(f"state holds {counts.size} overlap bins, expected "
                                 f"{self.overlap_counts.size}")
            self.overlap_counts[:] = counts
        return self
