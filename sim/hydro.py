"""Terminal velocities under gravity at the three hydrodynamic levels.

The model (README, "The model"): R . v_t = F with F = -e_z on every mobile
sphere (force unit 6 pi mu a U0, velocity unit U0).

- ``none``: free draining, v_t = -e_z.
- ``rpy``: far field only, v_t = M F with M the periodic RPY mobility
  (Beenakker 1986 Ewald sum, k = 0 term left out: zero mean volume flux).
- ``sd``: Stokesian dynamics (Brady & Bossis 1988), R = M^-1 + lubrication
  (:mod:`sim.resistance`), solved for v_t by Cholesky.

Fixed spheres (the optional wall) have v = 0: with a resistance R the
mobile block is solved, R_mm v_m = F_m. (For ``rpy`` this equals the Schur
complement of the mobility, so the wall is hydrodynamically felt.)

Public functions take 3-D positions; the simulation uses
:class:`HydroModel`, the in-plane fast path of a monolayer (every centre at
y = 0, so v_y = 0 exactly and only 2 degrees of freedom per sphere enter).

Two paths compute the same model: ``method="dense"`` forms the (2N, 2N)
mobility (tabulated, or by the direct Ewald sum) and solves by Cholesky,
O(N^2) memory and O(N^3) work; ``method="pipe"`` (:mod:`sim.pipe`) uses
the structure of a narrow cross-section (a closed-form 1D mean mode plus a
far field local in z) at O(N) cost: the far-field product, and for sd
GMRES on the exact force balance preconditioned by a banded (skyline) LU of
its near field. ``"auto"``
takes the pipe path where it was measured faster (:data:`PIPE_AUTO_MIN_N`).
"""

from __future__ import annotations

import time

import numpy as np

from . import ewald
from .linalg import HydroError, check_info, potrf_potri, potrf_potrs
from .placement import find_overlap
from .mobility import (inplane_from_full, inplane_mobility, mobility_table,
                       rpy_settling_velocity)

__all__ = ["periodic_mobility", "terminal_velocities", "two_sphere_resistance",
           "resistance_matrix", "HydroModel", "HydroError", "choose_method", "PIPE_AUTO_MIN_N"]

periodic_mobility = ewald.periodic_mobility

#: smallest gap at which lubrication may be evaluated: X11A ~ 1/(4 gap), so
#: cond(R) ~ 1/gap must stay well below 1/eps (measured on a touching
#: seven-sphere cluster: gap floors 1e-6, 1e-9, 1e-12 agree to 1.4e-5 in its
#: speed; 1e-15 is off by 0.5-1 %)
MIN_GAP_FLOOR = 1e-12

#: smallest number of spheres (mobile + fixed) from which ``method="auto"``
#: takes the pipe path, per level (None: never). Measured by
#: ``granviz bench pipe`` in 6 x 2 x (N / 0.375): see the README, "Long pipes".
PIPE_AUTO_MIN_N = {"rpy": 100, "sd": 200}

METHODS = ("auto", "dense", "pipe", "table", "direct")


def choose_method(box, hydro, n_all, method="auto", repeated=False):
    """Resolve ``method`` to "table", "direct" or "pipe" for this cell and N.

    "dense" is the tabulated dense path unless the cell is so large that
    building its table would cost more than one direct sum (``repeated``:
    the model serves many configurations, so the table always pays);
    "auto" is the pipe path where :data:`PIPE_AUTO_MIN_N` says it is faster
    and the cell is narrow and long enough (:func:`sim.pipe.check_pipe_geometry`),
    else "dense".
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "auto":
        lim = PIPE_AUTO_MIN_N.get(hydro)
        method = "dense"
        if lim is not None and n_all >= lim:
            from .pipe import check_pipe_geometry
            try:
                check_pipe_geometry(box, 30.0)  # z_cut ~ 25 a at tol 1e-10
                method = "pipe"
            except ValueError:
                pass
    if method == "dense":
        method = "table" if repeated or box[0] * box[2] <= 4e3 else "direct"
    return method


def two_sphere_resistance(s):
    """Jeffrey & Onishi (1984) X11A, X12A, Y11A, Y12A at centre distance s (units of a).

    See :func:`sim.lubrication.two_sphere_resistance`.
    """
    from .lubrication import two_sphere_resistance as f
    return f(s)


def _as_positions(positions, name="positions"):
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains NaN or inf")
    return p


def terminal_velocities(positions, box, hydro="sd", fixed=None, *, tol=1e-10,
                        r_lub=4.0, gap_min=1e-6, method="auto"):
    """Terminal velocities under gravity -e_z on every mobile sphere.

    Parameters
    ----------
    positions : (N, 3) float array
        Sphere centres, units of a. For ``hydro="sd"`` and ``"rpy"`` the
        monolayer (every y equal) is required: the in-plane fast path is
        exact there.
    box : sequence of 3 float
        Cell sides (Lx, Ly, Lz).
    hydro : {"none", "rpy", "sd"}
    fixed : (N,) bool array, optional
        Mask of fixed (wall) spheres, whose velocity is 0.
    tol, r_lub, gap_min : float
        Ewald tolerance, lubrication cut-off and gap floor (see SimParams).
    method : {"auto", "dense", "pipe", "table", "direct"}
        "dense": the (2N, 2N) matrices, far field from the tabulated fast
        path ("table") or the direct Ewald sum ("direct", the reference),
        whichever is cheaper to set up for this cell; "pipe": the O(N)
        path of a narrow cross-section (:mod:`sim.pipe`; a cross-section
        too wide is a ValueError); "auto": the pipe path where it is
        measured faster (:func:`choose_method`).

    Returns
    -------
    (N, 3) float array
        Terminal velocities in units of U0 (zero rows for fixed spheres).
    """
    p = _as_positions(positions)
    box = tuple(float(b) for b in box)
    n = len(p)
    fixed = np.zeros(n, bool) if fixed is None else np.asarray(fixed, bool)
    if fixed.shape != (n,):
        raise ValueError(f"fixed must have shape ({n},), got {fixed.shape}")
    if hydro not in ("none", "rpy", "sd"):
        raise ValueError(f"hydro must be 'none', 'rpy' or 'sd', got {hydro!r}")
    if n and np.ptp(p[:, 1]) > 1e-12:
        raise ValueError("terminal_velocities needs a monolayer: every y must be equal")
    if hydro == "sd":
        # Lubrication has no meaning for overlapping spheres (it would be
        # evaluated at the gap floor: a silently wrong number). The RPY
        # far field is defined for overlaps (its overlap form).
        hit = find_overlap(p[:, [0, 2]], box[0], box[2])
        if hit is not None:
            i, j, r = hit
            raise ValueError(f"positions overlap: spheres {i} and {j} are {r:.6g} apart "
                             "(< 2); Stokesian dynamics needs non-overlapping spheres")
    mobile = ~fixed
    xz_all = np.ascontiguousarray(np.concatenate([p[mobile][:, [0, 2]], p[fixed][:, [0, 2]]]))
    model = HydroModel(box, hydro, n_mobile=int(mobile.sum()), tol=tol, r_lub=r_lub,
                       gap_min=gap_min, method=choose_method(box, hydro, n, method))
    vt2 = model.terminal_velocities(xz_all)
    out = np.zeros((n, 3))
    out[np.flatnonzero(mobile), 0] = vt2[:, 0]
    out[np.flatnonzero(mobile), 2] = vt2[:, 1]
    return out


class HydroModel:
    """Terminal velocities of a monolayer in one cell (the simulation's path).

    Parameters
    ----------
    box : tuple of 3 float
    hydro : {"none", "rpy", "sd"}
    n_mobile : int
        The first ``n_mobile`` spheres passed to :meth:`terminal_velocities`
        are mobile; the rest are fixed.
    tol, spacing : float
        Ewald tolerance and spacing of the fast-path table.
    r_lub, gap_min : float
        Lubrication cut-off and gap floor.
    direct : bool
        Dense path with the direct Ewald sum (same as method="direct").
    method : {"dense", "pipe", "auto", "table", "direct"}
        As in :func:`terminal_velocities`; "auto" decides with ``n_all``
        (default ``n_mobile``: spheres mobile + fixed).
    n_all : int, optional

    Attributes
    ----------
    method : str
        The path taken: "table", "direct" or "pipe".
    pipe : sim.pipe.PipeSolver or None
        The pipe path's solver (its ``last`` holds iterations and residual).
    timings : dict
        Accumulated seconds in "mobility", "lubrication" and "solve".
    n_lub_pairs : int
        Pair images that entered the last lubrication assembly.
    """

    def __init__(self, box, hydro, n_mobile, *, tol=1e-10, spacing=0.1, r_lub=4.0,
                 gap_min=1e-6, direct=False, method="table", n_all=None):
        self.box = tuple(float(b) for b in box)
        if direct:
            method = "direct"
        method = choose_method(self.box, hydro, n_mobile if n_all is None else int(n_all),
                               method, repeated=True)
        self.method = method
        direct = method == "direct"
        self.hydro = hydro
        self.n_mobile = int(n_mobile)
        self.r_lub = float(r_lub)
        self.gap_min = float(gap_min)
        if not MIN_GAP_FLOOR <= self.gap_min < 1.0:
            raise ValueError(
                f"gap_min must lie in [{MIN_GAP_FLOOR:g}, 1), got {gap_min!r}: below "
                f"{MIN_GAP_FLOOR:g} the lubrication stiffness 1/(4 gap) makes the resistance "
                "matrix singular to double precision")
        if hydro == "sd" and not 2.0 <= self.r_lub <= 10.0:
            raise ValueError(f"r_lub must lie in [2, 10] (the tabulated range), got {r_lub!r}")
        self.timings = {"mobility": 0.0, "lubrication": 0.0, "solve": 0.0}
        self.n_lub_pairs = 0
        self.table = None
        self.pipe = None
        self.tol = float(tol)
        self.direct = bool(direct)
        if hydro != "none" and method == "pipe":
            from .pipe import PipeSolver
            self.pipe = PipeSolver(self.box, hydro, self.n_mobile, tol=self.tol,
                                   r_lub=self.r_lub, gap_min=self.gap_min)
            self.timings = self.pipe.timings
        elif hydro != "none" and not self.direct:
            self.table = mobility_table(self.box, float(tol), float(spacing))
        if hydro == "sd":
            from .resistance import add_lubrication
            self._add_lubrication = add_lubrication

    def mobility(self, xz_all):
        """(2n, 2n) in-plane periodic mobility of all spheres (fast path)."""
        if self.pipe is not None:
            return self.pipe.mobility_matrix(xz_all)
        if self.direct:
            pos = np.column_stack([xz_all[:, 0], np.zeros(len(xz_all)), xz_all[:, 1]])
            return np.ascontiguousarray(inplane_from_full(
                ewald.periodic_mobility(pos, self.box, tol=self.tol)))
        t = self.table
        out = np.empty((2 * len(xz_all), 2 * len(xz_all)))
        return inplane_mobility(xz_all, *t.args, t.self_xx, t.self_zz, out)

    def terminal_velocities(self, xz_all):
        """(n_mobile, 2) in-plane terminal velocities (vx, vz), units of U0.

        Parameters
        ----------
        xz_all : (n, 2) float array
            In-plane centres, mobile spheres first, then fixed ones.
        """
        nm = self.n_mobile
        n_all = len(xz_all)
        if self.hydro == "none":
            out = np.zeros((nm, 2))
            out[:, 1] = -1.0
            return out
        if self.pipe is not None:
            v = self.pipe.terminal_velocities(xz_all)
            self.n_lub_pairs = self.pipe.last["n_lub_pairs"]
            return v
        tm = self.timings
        t0 = time.perf_counter()
        if self.hydro == "rpy" and n_all == nm and not self.direct:
            t = self.table
            out = np.empty((nm, 2))
            rpy_settling_velocity(xz_all, *t.args, t.self_zz, out)
            tm["mobility"] += time.perf_counter() - t0
            return out
        m = self.mobility(xz_all)
        t1 = time.perf_counter()
        tm["mobility"] += t1 - t0
        # m is symmetric, so LAPACK sees its buffer as the same matrix and
        # works on the C upper triangle, in place and without the GIL
        check_info(potrf_potri(m, 2 * n_all), "the mobility matrix")
        # the C upper triangle of m now holds M^-1
        t2 = time.perf_counter()
        tm["solve"] += t2 - t1
        if self.hydro == "sd":
            lx, ly, lz = self.box
            self.n_lub_pairs = self._add_lubrication(m, xz_all, ly, lx, lz, self.r_lub,
                                                     self.gap_min)
        t3 = time.perf_counter()
        tm["lubrication"] += t3 - t2
        # the mobile block is the leading (2 nm, 2 nm) block of m: LAPACK
        # addresses it in place through the leading dimension
        v = np.zeros(2 * nm)
        v[1::2] = -1.0
        check_info(potrf_potrs(m, 2 * nm, v), "the resistance matrix")
        tm["solve"] += time.perf_counter() - t3
        return v.reshape(nm, 2)


def resistance_matrix(positions, box, *, r_lub=4.0, gap_min=1e-6, tol=1e-10, method="direct"):
    """In-plane Stokesian-dynamics resistance R = M^-1 + lubrication (2N, 2N).

    Parameters
    ----------
    positions : (N, 3) float array
        A monolayer (every y equal), units of a.
    box : sequence of 3 float
    r_lub, gap_min, tol : float
        As in :class:`sim.SimParams`.
    method : {"direct", "table"}
        Far field from the direct Ewald sum (default, the reference) or
        the fast-path table.

    Returns
    -------
    (2N, 2N) float array
        Symmetric, ordered [x0, z0, x1, z1, ...], units of 6 pi mu a.
    """
    from .linalg import spd_inverse
    from .resistance import add_lubrication

    p = _as_positions(positions)
    if len(p) and np.ptp(p[:, 1]) > 1e-12:
        raise ValueError("resistance_matrix needs a monolayer: every y must be equal")
    box = tuple(float(b) for b in box)
    xz = np.ascontiguousarray(p[:, [0, 2]])
    model = HydroModel(box, "rpy", len(p), tol=tol, direct=(method == "direct"))
    r = spd_inverse(model.mobility(xz))
    add_lubrication(r, xz, box[1], box[0], box[2], float(r_lub), float(gap_min))
    return r
