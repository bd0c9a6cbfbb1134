"""Simulation parameters, validated on construction.

Units (Ichiki 1995; the README's "The model"): length in sphere radius a, velocity in the single-sphere
settling velocity U0, time in a/U0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

HYDRO_LEVELS = ("none", "rpy", "sd")
RESTITUTION_RULES = ("elastic", "wet")
CONTACT_MODES = ("exact", "paper")
#: Lubrication gap floor of each contact mode when ``gap_min`` is not given,
#: units of a ("paper": the author's max(r, 2.0000000001), sim.overlap.PAPER_GAP).
DEFAULT_GAP_MIN = {"exact": 1e-6, "paper": 1e-10}

#: Paper runs of Ichiki (1995), Table I: (St', N), all in a 6 x 2 x 80 cell;
#: then run (b) in longer pipes (entries with their own "box").
PRESETS = {
    "a": {"st": 0.0, "n": 30},
    "b": {"st": 10.0, "n": 30},
    "c": {"st": 100.0, "n": 30},
    "d": {"st": 10.0, "n": 15},
    "e": {"st": math.inf, "n": 30},
    # long pipes at the paper's density N = 0.375 Lz, St' as in run (b)
    "b320": {"st": 10.0, "n": 120, "box": (6.0, 2.0, 320.0)},
    "b1280": {"st": 10.0, "n": 480, "box": (6.0, 2.0, 1280.0)},
}


def _real(name, value, *, allow_inf=False):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"SimParams.{name} must be a number, got {value!r}") from None
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise ValueError(f"SimParams.{name} must be a finite number, got {value!r}")
    return x


def _integer(name, value):
    if isinstance(value, bool):
        raise ValueError(f"SimParams.{name} must be an integer, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"SimParams.{name} must be an integer, got {value!r}") from None
    if not math.isfinite(x) or x != int(x):
        raise ValueError(f"SimParams.{name} must be an integer, got {value!r}")
    return int(x)


@dataclass(frozen=True)
class SimParams:
    """Parameters of one monolayer pipe-flow simulation.

    Parameters
    ----------
    st : float
        Effective Stokes number St' (>= 0; ``math.inf`` is paper run (e):
        ballistic motion from the initial terminal velocities).
    n : int
        Number of mobile spheres (>= 1).
    box : tuple of 3 float
        Cell sides (Lx, Ly, Lz) in units of a, each >= 2. Periodic in all
        three directions; Ly = 2 makes each sphere touch its own y-images.
    hydro : {"none", "rpy", "sd"}
        Hydrodynamic level (:mod:`sim.hydro`).
    wall : bool
        Add a column of fixed touching spheres along z at x = 0.
    seed : int
        Seed of the random initial placement (>= 0).
    dt : float
        Time step in a/U0 (> 0). The default 0.1 divides the 0.3 sampling
        interval and changes V-bar by less than 1 % when halved in every
        paper run (measured; figures in the README, "Speed").
    r_lub : float
        Centre distance below which lubrication corrections enter (``sd``),
        in units of a; >= 2.
    tol : float
        Ewald tolerance used to build the periodic mobility (0 < tol < 1).
    table_spacing : float
        Grid spacing of the fast-path pair-mobility table, in units of a.
    hydro_every : int
        Recompute terminal velocities at least every this many steps (>= 1).
    hydro_move : float
        If > 0, also recompute them as soon as any sphere has moved more
        than this distance (units of a) since the last update; 0 is off.
    gap_min : float, optional
        Smallest surface gap (units of a) at which lubrication is
        evaluated; closer (and, with ``contact="paper"``, overlapping)
        pairs use this gap. Never evaluate at gap 0. Default (None): the
        contact mode's, 1e-6 for "exact", 1e-10 for "paper"
        (:data:`DEFAULT_GAP_MIN`); the field then holds that number.
    hydro_method : {"auto", "dense", "pipe"}
        Dense matrices, the O(N) pipe path (:mod:`sim.pipe`), or whichever
        is measured faster for this cell and N (:func:`sim.hydro.choose_method`).
    restitution : {"elastic", "wet"}
        Contact rule at St' > 0: "elastic" (the paper's) or "wet", the
        restitution e = exp(-35 / St_impact) of a sphere in a viscous
        fluid with St_impact = St' u_n (:func:`sim.collisions.restitution`).
    rest_speed : float
        Resting threshold, U0 (>= 0; 0 is off, the paper's pure rule). At
        finite St' > 0 a contact whose rebound speed e u_n would fall below
        it, or the second contact of a pair within one step, rests: its
        normal relative velocity is held at zero while the pair is pressed
        together, and released as soon as the motion would separate it
        (:mod:`sim.collisions`). Default 0.01, measured: Table II's
        quantities for runs (b)-(d) (5 seeds) move by at most 0.97 combined
        errors from those of rest_speed 0 (0.001: at most 1.07), while the
        storms of dense clusters at St' = 10 and 1, N = 60, are gone (no
        step at the event cap; the pure rule bounces a pressed pair ever
        more often). St' = 0 and inf never rest.
    rest_overlap : float
        Overlap (units of a, in [0, 0.01)) that a contact coming to rest may
        make before its cluster's projection holds it: a rest whose overlap
        by the end of the step is bounded by this waits for the next
        projection of its cluster (at the latest the next step's), which
        pushes the overlap out at most at ``sim.collisions.REST_PUSH``
        (1e-3 U0, a tenth of the default rest_speed; :mod:`sim.collisions`).
        0 projects every rest at the moment of contact. Lubrication is
        floored at ``gap_min`` anyway, so the hydrodynamics cannot tell such
        a pair from a touching one. Default 1e-3, measured (README,
        "Contacts in dense clusters"): every dense row of ``granviz bench
        collisions`` within 2x of its first window, and Table II's
        quantities for runs (b)-(d) (20 seeds) within 2.25 combined errors
        of rest_overlap 0, V-bar within 1.54.
    """

    st: float = 10.0
    n: int = 30
    box: tuple = (6.0, 2.0, 80.0)
    hydro: str = "sd"
    wall: bool = False
    seed: int = 0
    dt: float = 0.1
    r_lub: float = 4.0
    tol: float = 1e-10
    table_spacing: float = 0.1
    hydro_every: int = 1
    hydro_move: float = 0.0
    gap_min: float = None
    hydro_method: str = "auto"
    restitution: str = "elastic"
    rest_speed: float = 0.01
    contact: str = "exact"
    rest_overlap: float = 1e-3

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        st = _real("st", self.st, allow_inf=True)
        if st < 0:
            raise ValueError(f"SimParams.st must be >= 0 (St' is a Stokes number), got {self.st!r}")
        set_("st", st)
        n = _integer("n", self.n)
        if n < 1:
            raise ValueError(f"SimParams.n must be >= 1, got {self.n!r}")
        set_("n", n)
        try:
            box = tuple(self.box)
        except TypeError:
            raise ValueError(f"SimParams.box must be three numbers (Lx, Ly, Lz), got {self.box!r}") from None
        if len(box) != 3:
            raise ValueError(f"SimParams.box must be three numbers (Lx, Ly, Lz), got {self.box!r}")
        box = tuple(_real(f"box[{i}]", b) for i, b in enumerate(box))
        for i, b in enumerate(box):
            if b < 2.0:
                raise ValueError(
                    f"SimParams.box[{i}] = {b} is smaller than a sphere diameter (2)")
        set_("box", box)
        if not isinstance(self.hydro, str) or self.hydro not in HYDRO_LEVELS:
            raise ValueError(
                f"SimParams.hydro must be one of {HYDRO_LEVELS}, got {self.hydro!r}")
        if not isinstance(self.wall, (bool, int)) or self.wall not in (0, 1):
            raise ValueError(f"SimParams.wall must be True or False, got {self.wall!r}")
        set_("wall", bool(self.wall))
        seed = _integer("seed", self.seed)
        if seed < 0:
            raise ValueError(f"SimParams.seed must be >= 0, got {self.seed!r}")
        set_("seed", seed)
        dt = _real("dt", self.dt)
        if dt <= 0:
            raise ValueError(f"SimParams.dt must be > 0, got {self.dt!r}")
        set_("dt", dt)
        r_lub = _real("r_lub", self.r_lub)
        if not 2.0 <= r_lub <= 10.0:
            raise ValueError(f"SimParams.r_lub must lie in [2, 10] (contact distance to the "
                             f"tabulated lubrication range), got {self.r_lub!r}")
        set_("r_lub", r_lub)
        tol = _real("tol", self.tol)
        if not 0.0 < tol < 1.0:
            raise ValueError(f"SimParams.tol must lie in (0, 1), got {self.tol!r}")
        set_("tol", tol)
        h = _real("table_spacing", self.table_spacing)
        if not 0.0 < h <= 1.0:
            raise ValueError(f"SimParams.table_spacing must lie in (0, 1], got {self.table_spacing!r}")
        set_("table_spacing", h)
        k = _integer("hydro_every", self.hydro_every)
        if k < 1:
            raise ValueError(f"SimParams.hydro_every must be >= 1, got {self.hydro_every!r}")
        set_("hydro_every", k)
        mv = _real("hydro_move", self.hydro_move)
        if mv < 0:
            raise ValueError(f"SimParams.hydro_move must be >= 0 (0 is off), got {self.hydro_move!r}")
        set_("hydro_move", mv)
        if not isinstance(self.contact, str) or self.contact not in CONTACT_MODES:
            raise ValueError(f"SimParams.contact must be one of {CONTACT_MODES}, "
                             f"got {self.contact!r}")
        g = _real("gap_min", DEFAULT_GAP_MIN[self.contact] if self.gap_min is None
                  else self.gap_min)
        if not 1e-12 <= g < 1.0:
            raise ValueError(f"SimParams.gap_min must lie in [1e-12, 1) (below 1e-12 the "
                             f"resistance is singular to double precision), got {self.gap_min!r}")
        set_("gap_min", g)
        if self.hydro_method not in ("auto", "dense", "pipe"):
            raise ValueError(f"SimParams.hydro_method must be 'auto', 'dense' or 'pipe', "
                             f"got {self.hydro_method!r}")
        if not isinstance(self.restitution, str) or self.restitution not in RESTITUTION_RULES:
            raise ValueError(f"SimParams.restitution must be one of {RESTITUTION_RULES}, "
                             f"got {self.restitution!r}")
        rs = _real("rest_speed", self.rest_speed)
        if rs < 0:
            raise ValueError(f"SimParams.rest_speed must be >= 0 (0 is off), got {self.rest_speed!r}")
        set_("rest_speed", rs)
        ro = _real("rest_overlap", self.rest_overlap)
        if not 0.0 <= ro < 0.01:
            raise ValueError(f"SimParams.rest_overlap must lie in [0, 0.01) (units of a; 0 is "
                             f"off), got {self.rest_overlap!r}")
        set_("rest_overlap", ro)

    @classmethod
    def preset(cls, name, **overrides):
        """Parameters of preset ``name``: paper run "a" ... "e" (Table I), or a long pipe."""
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
        kw = dict(PRESETS[name])
        kw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**kw)

    def replace(self, **changes):
        """A copy with ``changes`` applied (validated again).

        A change of ``contact`` without ``gap_min`` takes the new mode's gap
        floor when the old one was the old mode's default.
        """
        if ("contact" in changes and "gap_min" not in changes
                and self.gap_min == DEFAULT_GAP_MIN[self.contact]):
            changes["gap_min"] = None
        return replace(self, **changes)

    def to_dict(self):
        """Plain dict of every field (box as a list), e.g. for run files."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["box"] = list(d["box"])
        return d

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`; unknown keys are an error, missing ones take defaults

        (so that parameters stored before a field existed still load).
        """
        names = {f.name for f in fields(cls)}
        extra = set(d) - names
        if extra:
            raise ValueError(f"unknown SimParams fields: {sorted(extra)}")
        if "rest_speed" not in d:
            # stored before resting existed: those runs ran without it (the
            # default became 0.01 later)
            d = {**d, "rest_speed": 0.0}
        if "rest_overlap" not in d:
            # stored before deferred rests existed: every rest was projected at once
            d = {**d, "rest_overlap": 0.0}
        return cls(**{k: (tuple(v) if k == "box" else v) for k, v in d.items()})
