"""The paper's claims beyond Table II, each with a number, an error bar and a verdict.

K. Ichiki, *Hydrodynamic effects in density waves of granular flows*
(adap-org/9505004, 1995) says more in words than its tables hold: run (a)
forms "one sharp cluster" whose inside freezes, (b) and (c) broader ones, N
= 60 freezes like St' = 0, (d)'s waves are unsteady, a wall acts like a
larger St', every run but (e) leaves the uniform state, and the mean
velocity is a decreasing function of the density (the basis of kinematic
waves).  Each claim becomes a :class:`Claim` record: the paper's words, the
metric, the paper's value (mostly words: the paper gives no number), ours
with its standard error over seeds, the run settings and a verdict
("holds", "fails" or "partly") by a rule written in the record function's
docstring.

The measures come from :func:`granviz.runs.measures.measure_run` on
run files (one per seed) over the window after the transient; errors are
standard errors over seeds (:func:`granviz.paper.table2.seed_stat`).

Claims run here (:func:`run_claims`) with the exact model:
``a_frozen_exact``, ``bc_broad``, ``d_unsteady``, ``uniform_unstable``,
``wall_larger_st``, ``kinematic_wave``; and with the paper's own stepping
(``SimParams(contact="paper")``, :mod:`sim.overlap`): ``a_frozen_paper``,
run (a) at each time step of :data:`PAPER_DT_SCAN` (records
``a_frozen_paper_dt<dt>``, then the scan's summary).  ``n60_frozen`` needs
the simulator's resting contacts; its record function is here and takes the
same analyses.

Kinematic waves
---------------
U(phi) is the mean downward terminal velocity of uniform random
configurations (:func:`sim.placement.random_placement`, terminal velocities
by :func:`sim.hydro.terminal_velocities`, no time stepping) in the cell of
the runs.  phi is the **volume fraction** ``N (4/3) pi a^3 / (Lx Ly Lz)``:
Batchelor's (1972) dilute law ``U/U0 = 1 - 6.55 phi`` and the
Richardson-Zaki (1954) law ``U = U1 (1 - phi)^n`` with n ~ 4.5-4.8 are
written in it (the monolayer's area fraction is 3/2 of it in a cell with
Ly = 2).  Each seed s gives one curve U_s(phi) over the N of the list; each
curve is fitted by Richardson-Zaki with U1 free (a sphere touching its own
y-images settles slower than U0 even alone), by a line over the dilute
points (N <= 20) and by a quadratic.  Kinematic-wave theory (Lighthill &
Whitham 1955; for sedimentation Kynch 1952) moves a density disturbance at

    c(phi) = d(phi U)/d phi = U1 (1 - phi)^(n - 1) (1 - (n + 1) phi),

which is independent of how phi is normalised; the record compares it with
the pattern speed V_c of the runs at their density.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, fields

import numpy as np

from granviz.checks import json_safe
from granviz.paper.table2 import seed_stat

__all__ = ["VERDICTS", "CLAIM_IDS", "PAPER_WORDS", "Claim", "FROZEN_FRACTION", "FROZEN_MOTION",
           "LEAVES_UNIFORM", "BATCHELOR_SLOPE", "RICHARDSON_ZAKI_N", "KW_NS", "KW_SEEDS",
           "volume_fraction", "settling_curve", "fit_settling_curve", "kinematic_wave_speed",
           "uniform_baseline", "frozen_verdict", "a_frozen_exact_record",
           "a_frozen_paper_records", "a_frozen_paper_record", "PAPER_DT_SCAN",
           "PAPER_DT_SAMPLE", "bc_broad_record", "n60_frozen_record",
           "d_unsteady_record", "wall_larger_st_record", "uniform_unstable_record",
           "kinematic_wave_record", "CLAIM_RUNS", "plan_claim_runs", "build_records",
           "claims_markdown", "claims_html", "claims_figures", "write_claims", "run_claims"]

#: Verdicts a record may carry.
VERDICTS = ("holds", "fails", "partly")

#: Every claim id, in the order of the table (the dt scan adds ids
#: ``a_frozen_paper_dt<dt>``).
CLAIM_IDS = ("a_frozen_exact", "a_frozen_paper", "bc_broad", "n60_frozen", "d_unsteady",
             "wall_larger_st", "uniform_unstable", "restitution_b", "restitution_c",
             "kinematic_wave")

#: The paper's words for each claim (Ichiki 1995, LaTeX markup removed).
PAPER_WORDS = {
    "a_frozen": "We can also observed that one sharp cluster are formed and the internal "
                "motions of particles in the cluster almost freeze in St'=0",
    "bc_broad": "one sharp cluster are formed and the internal motions of particles in the "
                "cluster almost freeze in St'=0 and otherwise broader cluster appears.",
    "n60_frozen": "If the number of particles become large (N=60), internal motions of "
                  "particles is weakened. Thus dynamical effects are suppressed and particles "
                  "are almost frozen in cluster like in the case of St'=0.",
    "d_unsteady": "If the number of particles becomes small (N=15), which is (d) in Table I, "
                  "density waves seem to be unstable though they are observed.",
    "wall_larger_st": "It is found from the simulation that the wall enhances the horizontal "
                      "motions and the collisional effects when St' is finite. The system "
                      "with wall behaves like that without wall but with larger St'.",
    "uniform_unstable": "The figure shows that uniform state is unstable in all case. [...] "
                        "The simulation (e) is presented as the example with no density "
                        "waves for comparison",
    "kinematic_wave": "Hydrodynamic effect is realized as the mean velocity of particles "
                      "depending on the local density, which is in general decreasing "
                      "function of the density. [...] The kinematic waves have been studied "
                      "as the model of traffic flows",
}

#: Largest-cluster fraction from which the largest cluster is "one cluster":
#: four in five spheres linked (a few spheres falling from it are allowed).
FROZEN_FRACTION = 0.8

#: Internal motion (rms velocity relative to the cluster's mean, over V-bar)
#: below which a cluster is "almost frozen": its members move within 10 %
#: of the settling speed of each other.
FROZEN_MOTION = 0.1

#: A run has left the uniform state when its uniformity index exceeds this
#: multiple of the index of random uniform configurations at the same N
#: (and by more than two standard errors): a slab-count variance half as
#: large again as that of the uniform state.
LEAVES_UNIFORM = 1.5

#: Batchelor (1972): U/U0 = 1 - 6.55 phi, phi the volume fraction.
BATCHELOR_SLOPE = -6.55

#: Richardson-Zaki exponent range for low Reynolds numbers (n about 4.5-4.8).
RICHARDSON_ZAKI_N = (4.5, 4.8)

#: Sphere counts of the settling curve U(phi) (N = 5 ... 60).
KW_NS = tuple(range(5, 61, 5))

#: Seeds (random configurations) per N of the settling curve.
KW_SEEDS = 32

#: Largest N of the dilute (straight-line) fit of U(phi).
KW_DILUTE_N = 20

#: Two results agree when they differ by at most this many combined
#: standard errors ...
AGREE_SIGMA = 2.0
#: ... or by at most this fraction of the prediction (a floor for errors
#: too small to mean anything beyond the model).
AGREE_REL = 0.1

#: No-wall St' values scanned to match the wall run (St' = 10 with a wall).
WALL_ST_SCAN = (10.0, 30.0, 100.0, 300.0, 1000.0)

#: Time steps of the paper-stepping scan of run (a), a/U0.  The paper gives
#: none; 0.05 is this project's finest, 1.0 a sphere radius per step at U0.
PAPER_DT_SCAN = (0.05, 0.1, 0.3, 0.5, 1.0)

#: Sampling interval of the scan's runs, a/U0: a multiple of every dt of
#: :data:`PAPER_DT_SCAN` (the paper's 0.3 is not one of 0.5 and 1.0).  The
#: frozen-cluster measures use the particle frames (every 15 a/U0, as in the
#: other claims' runs), not the sampled series.
PAPER_DT_SAMPLE = 3.0


@dataclass(frozen=True)
class Claim:
    """One claim of the paper, measured.

    Attributes
    ----------
    id : str
        One of :data:`CLAIM_IDS` (or ``a_frozen_paper_dt<dt>``).
    claim : str
        The paper's words (:data:`PAPER_WORDS`).
    metric : str
        What "ours" measures, with units.
    paper : object
        The paper's value: a number, or words where it gives none.
    ours : float or dict
        Our value (mean over seeds), or one per sub-metric / run.
    error : float or dict
        Standard error of ``ours`` over seeds (same structure).
    seeds : int
        Seeds per run (the smallest over the runs used).
    verdict : {"holds", "fails", "partly"}
    notes : str
        The verdict rule as applied, and what else matters.
    settings : dict
        The runs: St', N, box, hydro, dt, wall, contact, window, seeds, files.
    dt : float, optional
        Time step of a dt-scan record (a/U0).
    extra : dict
        More fields written at the top level of the JSON record (e.g.
        ``c_n30``, ``c_n15``, ``fit``, ``overlap``).
    """

    id: str
    claim: str
    metric: str
    paper: object
    ours: object
    error: object
    seeds: int
    verdict: str
    notes: str
    settings: dict
    dt: float | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}, got {self.verdict!r}")

    def to_dict(self):
        """The JSON record: the fields above, ``extra`` merged in, ``dt`` only when set."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "extra"}
        if d["dt"] is None:
            del d["dt"]
        for k, v in self.extra.items():
            if k in d:
                raise ValueError(f"extra field {k!r} would replace a record field")
            d[k] = v
        return json_safe(d)


# ---------------------------------------------------------------------------
# helpers over seeds

def _stat(analyses, key, cap=None):
    vals = [float(a[key]) for a in analyses]
    if cap is not None:
        vals = [min(v, c) for v, c in zip(vals, cap)]
    return seed_stat(vals, "seeds")


def _check_analyses(analyses, name):
    analyses = list(analyses)
    if not analyses:
        raise ValueError(f"{name} is empty: a claim needs the analyses of its seeds")
    return analyses


def _settings(analyses):
    """The run settings of one group of seeds (same parameters but the seed)."""
    a0 = analyses[0]
    p = a0["params"]
    return {"st": p.st, "n": p.n, "box": list(p.box), "hydro": p.hydro, "dt": p.dt,
            "wall": bool(p.wall), "contact": a0.get("contact", "exact"),
            "window": [min(a["t_start"] for a in analyses),
                       min(a["t_last"] for a in analyses)],
            "seeds": [int(a["params"].seed) for a in analyses],
            "files": [os.path.basename(a["path"]) for a in analyses]}


def _differs(x, y):
    """x - y in combined standard errors (NaN errors count as 0)."""
    e = math.sqrt(sum(v * v for v in (x["err"], y["err"]) if np.isfinite(v)))
    d = x["mean"] - y["mean"]
    return d / e if e > 0 else (math.inf if d > 0 else -math.inf if d < 0 else 0.0)


def _agrees(ours, err, pred, pred_err):
    """|ours - pred| within AGREE_SIGMA combined errors or AGREE_REL of |pred|."""
    if not (np.isfinite(ours) and np.isfinite(pred)):
        return False
    e = math.sqrt(sum(v * v for v in (err, pred_err) if np.isfinite(v)))
    return abs(ours - pred) <= max(AGREE_SIGMA * e, AGREE_REL * abs(pred))


def _window_length(analyses):
    return min(a["t_last"] - a["t_start"] for a in analyses)


def _min_seeds(*groups):
    return min(len(g) for g in groups)


# ---------------------------------------------------------------------------
# the uniform state

def uniform_baseline(n, box, seeds=64, n_slabs=20):
    """Measures of uniform random configurations (the state every run starts from).

    Parameters
    ----------
    n : int
        Spheres.
    box : sequence of 3 float
        Cell, a.
    seeds : int
        Random configurations (:func:`sim.placement.random_placement`, seeds
        0 .. seeds - 1).
    n_slabs : int
        Slabs of the uniformity index.

    Returns
    -------
    dict
        ``uniformity_index`` and ``largest_cluster_fraction``: seed_stat
        dicts over single configurations (``err`` is the standard error of
        their mean).
    """
    from sim.placement import random_placement

    from granviz.analysis.clusters import largest_cluster_fraction, uniformity_index
    from granviz.analysis.density import slab_density

    box = tuple(float(b) for b in box)
    idx, frac = [], []
    for s in range(int(seeds)):
        xz = random_placement(int(n), box, s)
        counts = slab_density(xz[:, 1], box[2], n_slabs, "count")
        idx.append(uniformity_index(counts[None, :], int(n)))
        pos = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
        frac.append(largest_cluster_fraction(pos, box))
    return {"uniformity_index": seed_stat(idx, "configurations"),
            "largest_cluster_fraction": seed_stat(frac, "configurations"), "n": int(n),
            "seeds": int(seeds)}


def _leaves_uniform(stat, baseline):
    """The rule of :data:`LEAVES_UNIFORM` for one run's uniformity-index stat."""
    b = baseline["uniformity_index"]["mean"]
    e = stat["err"] if np.isfinite(stat["err"]) else 0.0
    return bool(stat["mean"] >= LEAVES_UNIFORM * b and stat["mean"] - AGREE_SIGMA * e > b)


# ---------------------------------------------------------------------------
# run (a): one frozen cluster

def frozen_verdict(fraction, motion, persists):
    """Verdict on "one sharp cluster ... internal motions almost freeze".

    Parameters
    ----------
    fraction : float
        Mean largest-cluster fraction over seeds.
    motion : float
        Mean internal motion of the largest cluster (over V-bar).
    persists : bool
        The largest cluster's membership autocorrelation stays above 1/e
        for half the measured window in every seed (its lifetime is inf).

    Returns
    -------
    verdict : str
        "holds": one cluster (``fraction >= FROZEN_FRACTION``), frozen
        (``motion <= FROZEN_MOTION``) and lasting (``persists``);
        "partly": one cluster or lasting, but not all three;
        "fails": neither one cluster nor lasting.
    rule : str
        The conditions as met, for the notes.
    """
    one = bool(np.isfinite(fraction) and fraction >= FROZEN_FRACTION)
    frozen = bool(np.isfinite(motion) and motion <= FROZEN_MOTION)
    ok = [f"one cluster (fraction >= {FROZEN_FRACTION:g}): {'yes' if one else 'no'}",
          f"frozen (internal motion <= {FROZEN_MOTION:g}): {'yes' if frozen else 'no'}",
          f"lasting (lifetime beyond half the window in every seed): "
          f"{'yes' if persists else 'no'}"]
    if one and frozen and persists:
        v = "holds"
    elif one or persists:
        v = "partly"
    else:
        v = "fails"
    return v, "; ".join(ok)


def _frozen_measures(analyses):
    frac = _stat(analyses, "largest_cluster_fraction")
    motion = _stat(analyses, "internal_motion")
    life = _stat(analyses, "cluster_lifetime_lower_bound")
    persists = all(math.isinf(a["cluster_lifetime"]) for a in analyses)
    return frac, motion, life, persists


def _frozen_record(cid, analyses, claim, extra=None, dt=None, note=""):
    frac, motion, life, persists = _frozen_measures(analyses)
    verdict, rule = frozen_verdict(frac["mean"], motion["mean"], persists)
    ours = {"largest_cluster_fraction": frac["mean"], "internal_motion": motion["mean"],
            "cluster_lifetime": life["mean"]}
    err = {"largest_cluster_fraction": frac["err"], "internal_motion": motion["err"],
           "cluster_lifetime": life["err"]}
    w = _window_length(analyses)
    dt_frame = max(float(a["dt_frame"]) for a in analyses)
    notes = (f"{rule}. Lifetime: lag where the pair membership autocorrelation of the "
             f"largest cluster falls below 1/e, at most half the window "
             f"({0.5 * w:.0f} a/U0; longer lifetimes are given as that bound), from frames "
             f"{dt_frame:g} a/U0 apart (a lifetime of a frame or two is resolution-limited).")
    if note:
        notes += " " + note
    return Claim(id=cid, claim=claim,
                 metric="largest-cluster fraction (gap < 0.2 a), internal motion of the "
                        "largest cluster (rms velocity relative to its mean / V-bar), "
                        "cluster lifetime (a/U0)",
                 paper={"largest_cluster_fraction": "one sharp cluster (~1)",
                        "internal_motion": "almost frozen (~0)",
                        "cluster_lifetime": "the cluster persists"},
                 ours=ours, error=err, seeds=len(analyses), verdict=verdict, notes=notes,
                 settings=_settings(analyses), dt=dt, extra=extra or {})


def a_frozen_exact_record(analyses):
    """``a_frozen_exact``: run (a) (St' = 0, N = 30) with the exact model.

    Parameters
    ----------
    analyses : list of dict
        :func:`granviz.runs.measures.measure_run` of each seed.

    Returns
    -------
    Claim
        Verdict by :func:`frozen_verdict`.
    """
    analyses = _check_analyses(analyses, "analyses")
    return _frozen_record("a_frozen_exact", analyses, PAPER_WORDS["a_frozen"])


def a_frozen_paper_records(analyses_by_dt):
    """``a_frozen_paper_dt<dt>``: run (a) with the paper's stepping, one record per dt.

    Parameters
    ----------
    analyses_by_dt : dict
        ``dt -> list of measure_run dicts`` (one per seed) of runs with
        ``contact="paper"``.

    Returns
    -------
    list of Claim
        In increasing dt; ids ``a_frozen_paper_dt<dt:g>`` with the ``dt``
        field; verdict by :func:`frozen_verdict` (does one frozen cluster
        form at this dt?); ``extra`` holds the overlaps of every step end of
        the whole runs (``overlap_steps`` of measure_run, the simulation's
        own record): ``overlap_max`` (deepest over every seed, a),
        ``overlap_median`` (median depth of the overlapping pair-steps of all
        seeds together, a, to a tenth of a decade:
        :func:`sim.overlap.overlap_median`), ``overlap_pair_steps`` (their
        number), ``overlap_histogram`` (counts summed over the seeds,
        with the edges) and ``seeds_frozen`` (seeds that alone meet all
        three conditions of :func:`frozen_verdict`).
    """
    from sim.overlap import overlap_median

    if not analyses_by_dt:
        raise ValueError("analyses_by_dt is empty: give the analyses of at least one dt")
    out = []
    for dt in sorted(analyses_by_dt, key=float):
        an = _check_analyses(analyses_by_dt[dt], f"analyses_by_dt[{dt!r}]")
        ov = [a["overlap_steps"] for a in an]
        edges = ov[0]["edges"]
        counts = np.sum([o["counts"] for o in ov], axis=0).astype(int).tolist() if edges else []
        n_tot = int(sum(counts))
        extra = {"overlap_max": max(o["max"] for o in ov),
                 "overlap_median": overlap_median(counts, edges) if n_tot else 0.0,
                 "overlap_pair_steps": n_tot,
                 "overlap_histogram": {"edges": edges, "counts": counts},
                 "seeds_frozen": sum(frozen_verdict(a["largest_cluster_fraction"],
                                                    a["internal_motion"],
                                                    math.isinf(a["cluster_lifetime"]))[0]
                                     == "holds" for a in an)}
        note = (f"Paper stepping at dt = {float(dt):g} (every step end of the whole runs): "
                f"deepest overlap {extra['overlap_max']:.3g} a, median "
                f"{extra['overlap_median']:.3g} a over {n_tot} overlapping pair-steps.")
        out.append(_frozen_record(f"a_frozen_paper_dt{float(dt):g}", an, PAPER_WORDS["a_frozen"],
                                  extra=extra, dt=float(dt), note=note))
    return out


def a_frozen_paper_record(dt_records):
    """``a_frozen_paper``: does the paper's own stepping give run (a)'s frozen cluster?

    The paper gives no time step, so the claim is tested over the scan:

    Parameters
    ----------
    dt_records : list of Claim
        :func:`a_frozen_paper_records` (one per dt).

    Returns
    -------
    Claim
        ``ours`` per dt (keys ``f"{dt:g}"``): largest-cluster fraction,
        internal motion, deepest overlap (a); ``extra`` ``dt_scan``,
        ``dt_frozen`` (the dts whose record holds) and ``verdicts``.
        Verdict: "holds" when some dt of the scan gives one frozen lasting
        cluster (its record holds), "partly" when none does but some
        record is partly, "fails" when every record fails.
    """
    recs = sorted(dt_records, key=lambda r: r.dt)
    if not recs:
        raise ValueError("dt_records is empty: give the records of at least one dt")
    key = {r.dt: f"{r.dt:g}" for r in recs}
    verdicts = {key[r.dt]: r.verdict for r in recs}
    frozen = [r.dt for r in recs if r.verdict == "holds"]
    if frozen:
        verdict = "holds"
    elif any(r.verdict == "partly" for r in recs):
        verdict = "partly"
    else:
        verdict = "fails"
    ours = {m: {key[r.dt]: r.ours[m] for r in recs}
            for m in ("largest_cluster_fraction", "internal_motion")}
    err = {m: {key[r.dt]: r.error[m] for r in recs} for m in ours}
    ours["overlap_max"] = {key[r.dt]: r.extra["overlap_max"] for r in recs}
    err["overlap_max"] = {key[r.dt]: None for r in recs}
    per = "; ".join(f"dt {key[r.dt]}: {r.verdict}, {r.extra['seeds_frozen']} of {r.seeds} "
                    f"seeds frozen (fraction "
                    f"{r.ours['largest_cluster_fraction']:.3g}, motion "
                    f"{r.ours['internal_motion']:.3g}, deepest overlap "
                    f"{r.extra['overlap_max']:.3g} a, median {r.extra['overlap_median']:.3g} a)"
                    for r in recs)
    notes = (f"The paper's stepping (the author's later public code: forward Euler with no "
             f"contact handling at St' = 0, lubrication evaluated as touching for overlapping "
             f"pairs) at each dt of the scan; the paper gives no dt. Verdict: holds when some "
             f"dt gives one frozen lasting cluster ({FROZEN_FRACTION:g}, {FROZEN_MOTION:g} "
             f"as in a_frozen_exact). Per dt: {per}. One frozen cluster at dt = "
             f"{', '.join(f'{d:g}' for d in frozen) if frozen else 'none of the scan'}.")
    settings = dict(recs[0].settings)
    settings["dt"] = [r.dt for r in recs]
    settings["files"] = [f for r in recs for f in r.settings["files"]]
    return Claim(id="a_frozen_paper", claim=PAPER_WORDS["a_frozen"],
                 metric="per time step dt (a/U0) of the paper's stepping: largest-cluster "
                        "fraction (gap < 0.2 a), internal motion of the largest cluster "
                        "(/ V-bar), deepest overlap 2 - r at a step end (a)",
                 paper={"dt": "not given", "largest_cluster_fraction": "one sharp cluster (~1)",
                        "internal_motion": "almost frozen (~0)"},
                 ours=ours, error=err, seeds=min(r.seeds for r in recs), verdict=verdict,
                 notes=notes, settings=settings,
                 extra={"dt_scan": [r.dt for r in recs], "dt_frozen": frozen,
                        "verdicts": verdicts})


# ---------------------------------------------------------------------------
# (b), (c): broader clusters; (d): unsteady waves; N = 60; the wall

def bc_broad_record(a, b, c, baseline):
    """``bc_broad``: runs (b), (c) form broader clusters than (a).

    Breadth is the integral density correlation length along z
    (:func:`granviz.analysis.clusters.density_correlation_length`, a).

    Verdict: "holds" if (b) and (c) are each broader than (a) by more than
    two combined standard errors and (a) has left the uniform state (its
    sharp cluster exists: :data:`LEAVES_UNIFORM`); "fails" if neither is
    broader; "partly" otherwise.

    Parameters
    ----------
    a, b, c : list of dict
        measure_run of each seed of runs (a), (b), (c).
    baseline : dict
        :func:`uniform_baseline` at N = 30.
    """
    groups = {k: _check_analyses(g, k) for k, g in (("a", a), ("b", b), ("c", c))}
    w = {k: _stat(g, "density_correlation_length") for k, g in groups.items()}
    frac = {k: _stat(g, "largest_cluster_fraction") for k, g in groups.items()}
    a_clustered = _leaves_uniform(_stat(groups["a"], "uniformity_index"), baseline)
    broader = {k: _differs(w[k], w["a"]) > AGREE_SIGMA for k in ("b", "c")}
    if all(broader.values()) and a_clustered:
        verdict = "holds"
    elif not any(broader.values()):
        verdict = "fails"
    else:
        verdict = "partly"
    notes = (f"(b) broader than (a): {'yes' if broader['b'] else 'no'} "
             f"({_differs(w['b'], w['a']):+.1f} combined errors); (c): "
             f"{'yes' if broader['c'] else 'no'} ({_differs(w['c'], w['a']):+.1f}); (a) left "
             f"the uniform state: {'yes' if a_clustered else 'no'}. Largest-cluster "
             f"fractions: " + ", ".join(f"({k}) {frac[k]['mean']:.2f} +- {frac[k]['err']:.2f}"
                                       for k in groups) + ".")
    return Claim(id="bc_broad", claim=PAPER_WORDS["bc_broad"],
                 metric="density correlation length along z (integral of the kymograph "
                        "autocorrelation up to its first zero), a",
                 paper="(b), (c) broader than (a)",
                 ours={k: v["mean"] for k, v in w.items()},
                 error={k: v["err"] for k, v in w.items()},
                 seeds=_min_seeds(*groups.values()), verdict=verdict, notes=notes,
                 settings={k: _settings(g) for k, g in groups.items()},
                 extra={"largest_cluster_fraction": {k: v["mean"] for k, v in frac.items()}})


def d_unsteady_record(d, b, baseline_d):
    """``d_unsteady``: (d) (N = 15) has density waves, but unsteady ones.

    Observed: (d) has left the uniform state (:data:`LEAVES_UNIFORM`
    against :func:`uniform_baseline` at N = 15) and its pattern moves down
    (V_c > 0 in every seed).  Unsteady: its pattern persistence
    (:func:`granviz.analysis.clusters.pattern_persistence`; inf capped at
    half the window) is shorter than (b)'s by more than two combined
    standard errors.

    Verdict: "holds" if observed and unsteady, "partly" if one of the two,
    "fails" if neither.

    Parameters
    ----------
    d, b : list of dict
        measure_run of the seeds of runs (d) and (b).
    baseline_d : dict
        :func:`uniform_baseline` at N = 15.
    """
    d = _check_analyses(d, "d")
    b = _check_analyses(b, "b")
    cap_d = [0.5 * (a["t_last"] - a["t_start"]) for a in d]
    cap_b = [0.5 * (a["t_last"] - a["t_start"]) for a in b]
    pd, pb = _stat(d, "pattern_persistence", cap_d), _stat(b, "pattern_persistence", cap_b)
    idx = _stat(d, "uniformity_index")
    vc = [a["V_c"] for a in d]
    observed = _leaves_uniform(idx, baseline_d) and all(np.isfinite(v) and v > 0 for v in vc)
    z = _differs(pb, pd)
    unsteady = z > AGREE_SIGMA
    verdict = "holds" if observed and unsteady else "partly" if observed or unsteady \
        else "fails"
    notes = (f"observed (uniformity index {idx['mean']:.2f} +- {idx['err']:.2f} against "
             f"{baseline_d['uniformity_index']['mean']:.2f} for random configurations, "
             f"V_c > 0 in every seed): {'yes' if observed else 'no'}; unsteady (pattern "
             f"persistence below (b)'s by > {AGREE_SIGMA:g} errors): "
             f"{'yes' if unsteady else 'no'} ({z:+.1f} errors). Persistence: lag where the "
             "co-moving profile correlation falls below 1/2, capped at half the window.")
    vcs = seed_stat(vc, "seeds")
    return Claim(id="d_unsteady", claim=PAPER_WORDS["d_unsteady"],
                 metric="pattern persistence (a/U0) of (d) and (b); uniformity index of (d)",
                 paper="waves observed in (d), less steady than in (b)",
                 ours={"persistence_d": pd["mean"], "persistence_b": pb["mean"],
                       "uniformity_index_d": idx["mean"], "V_c_d": vcs["mean"]},
                 error={"persistence_d": pd["err"], "persistence_b": pb["err"],
                        "uniformity_index_d": idx["err"], "V_c_d": vcs["err"]},
                 seeds=_min_seeds(d, b), verdict=verdict, notes=notes,
                 settings={"d": _settings(d), "b": _settings(b)})


def n60_frozen_record(analyses_by_n, st0=None):
    """``n60_frozen``: St' = 10 at N = 15, 30, 45, 60; N = 60 "almost frozen like St' = 0".

    Weakened: the internal motion at the largest N is below that at the
    smallest by more than two combined standard errors.  Frozen: at the
    largest N the largest-cluster fraction is at least
    :data:`FROZEN_FRACTION` and the internal motion at most
    :data:`FROZEN_MOTION`, or within two combined errors of the St' = 0
    reference when one is given.

    Verdict: "holds" if weakened and frozen, "partly" if one of them,
    "fails" if neither.

    Parameters
    ----------
    analyses_by_n : dict
        ``N -> list of measure_run dicts`` (St' = 10, at least two N).
    st0 : list of dict, optional
        measure_run of St' = 0 runs at the largest N (the reference).
    """
    if not analyses_by_n or len(analyses_by_n) < 2:
        raise ValueError("analyses_by_n needs at least two N")
    ns = sorted(int(k) for k in analyses_by_n)
    groups = {n: _check_analyses(analyses_by_n[n], f"analyses_by_n[{n}]") for n in ns}
    motion = {n: _stat(g, "internal_motion") for n, g in groups.items()}
    frac = {n: _stat(g, "largest_cluster_fraction") for n, g in groups.items()}
    lo, hi = ns[0], ns[-1]
    z = _differs(motion[lo], motion[hi])
    weakened = z > AGREE_SIGMA
    frozen = frac[hi]["mean"] >= FROZEN_FRACTION and motion[hi]["mean"] <= FROZEN_MOTION
    ref = None
    if st0:
        ref = _stat(_check_analyses(st0, "st0"), "internal_motion")
        frozen = frozen or (frac[hi]["mean"] >= FROZEN_FRACTION
                            and _differs(motion[hi], ref) <= AGREE_SIGMA)
    verdict = "holds" if weakened and frozen else "partly" if weakened or frozen else "fails"
    notes = (f"internal motion N = {lo}: {motion[lo]['mean']:.3g}, N = {hi}: "
             f"{motion[hi]['mean']:.3g} ({z:+.1f} combined errors): weakened "
             f"{'yes' if weakened else 'no'}; frozen at N = {hi} (fraction >= "
             f"{FROZEN_FRACTION:g} and motion <= {FROZEN_MOTION:g}"
             + (f" or within {AGREE_SIGMA:g} errors of St' = 0's {ref['mean']:.3g}" if ref
                else "") + f"): {'yes' if frozen else 'no'}.")
    return Claim(id="n60_frozen", claim=PAPER_WORDS["n60_frozen"],
                 metric="internal motion of the largest cluster (rms relative velocity / "
                        "V-bar) and largest-cluster fraction against N at St' = 10",
                 paper="internal motion weakened at N = 60, almost frozen like St' = 0",
                 ours={f"internal_motion_n{n}": motion[n]["mean"] for n in ns}
                 | {f"largest_cluster_fraction_n{n}": frac[n]["mean"] for n in ns},
                 error={f"internal_motion_n{n}": motion[n]["err"] for n in ns}
                 | {f"largest_cluster_fraction_n{n}": frac[n]["err"] for n in ns},
                 seeds=_min_seeds(*groups.values()), verdict=verdict, notes=notes,
                 settings={str(n): _settings(g) for n, g in groups.items()},
                 extra={"st0_internal_motion": None if ref is None else ref["mean"]})


def _matching_st(values, target):
    """St' at which the no-wall curve ``[(st, mean)]`` first reaches ``target``.

    Linear interpolation in log St' between neighbouring scan points whose
    values bracket the target; None when no segment does.
    """
    pts = sorted(values)
    for (s0, v0), (s1, v1) in zip(pts, pts[1:]):
        if (v0 - target) * (v1 - target) <= 0 and v0 != v1:
            f = (target - v0) / (v1 - v0)
            return float(math.exp(math.log(s0) + f * (math.log(s1) - math.log(s0))))
    return None


def wall_larger_st_record(wall, no_wall_by_st):
    """``wall_larger_st``: the wall enhances horizontal motion and collisions, like a larger St'.

    Measures: the horizontal velocity variance (U0^2) and the collision
    rate per sphere (events per a/U0).  Enhanced: the wall run (St' = 10)
    exceeds the no-wall run at the same St' by more than two combined
    standard errors.  Matching St': for each measure, the St' of the no-wall
    scan at which the measure equals the wall run's (interpolated in log
    St'; None when the scan does not reach it).

    Verdict: "holds" if both measures are enhanced and both matching St'
    exist, exceed the wall run's St' and lie within a factor 3 of each
    other; "partly" if at least one measure is enhanced; "fails" otherwise.

    Parameters
    ----------
    wall : list of dict
        measure_run of the seeds of the wall run.
    no_wall_by_st : dict
        ``St' -> list of measure_run dicts`` without a wall, including the
        wall run's St'.
    """
    wall = _check_analyses(wall, "wall")
    st_w = float(wall[0]["params"].st)
    scan = {float(s): _check_analyses(g, f"no_wall_by_st[{s!r}]")
            for s, g in no_wall_by_st.items()}
    if st_w not in scan:
        raise ValueError(f"no_wall_by_st must include the wall run's St' = {st_w:g}")
    keys = ("horizontal_velocity_variance", "collision_rate")
    ours, err, match, enhanced, z = {}, {}, {}, {}, {}
    for q in keys:
        w = _stat(wall, q)
        same = _stat(scan[st_w], q)
        z[q] = _differs(w, same)
        enhanced[q] = z[q] > AGREE_SIGMA
        curve = [(s, _stat(g, q)["mean"]) for s, g in scan.items()]
        match[q] = _matching_st(curve, w["mean"])
        ours[f"{q}_wall"], err[f"{q}_wall"] = w["mean"], w["err"]
        for s, g in sorted(scan.items()):
            st_ = _stat(g, q)
            ours[f"{q}_st{s:g}"], err[f"{q}_st{s:g}"] = st_["mean"], st_["err"]
    m = [match[q] for q in keys]
    consistent = (all(x is not None and x > st_w for x in m)
                  and max(m) / min(m) <= 3.0) if all(x is not None for x in m) else False
    if all(enhanced.values()) and consistent:
        verdict = "holds"
    elif any(enhanced.values()):
        verdict = "partly"
    else:
        verdict = "fails"
    notes = "; ".join(
        f"{q.replace('_', ' ')}: enhanced {'yes' if enhanced[q] else 'no'} "
        f"({z[q]:+.1f} combined errors), matching St' without wall "
        + ("beyond the scan" if match[q] is None else f"{match[q]:.3g}") for q in keys)
    notes += (f". No-wall scan St' = {', '.join(f'{s:g}' for s in sorted(scan))}. The wall "
              "column takes 2 a of the 6 a width, so the wall run is also denser.")
    return Claim(id="wall_larger_st", claim=PAPER_WORDS["wall_larger_st"],
                 metric="horizontal velocity variance (U0^2) and collision rate per sphere "
                        "(events per a/U0), wall at St' = 10 against no wall at St' scanned",
                 paper="both larger with the wall; equal to a no-wall run at a larger St'",
                 ours=ours, error=err, seeds=_min_seeds(wall, *scan.values()),
                 verdict=verdict, notes=notes,
                 settings={"wall": _settings(wall)}
                 | {f"st{s:g}": _settings(g) for s, g in sorted(scan.items())},
                 extra={"matching_st": match})


def uniform_unstable_record(by_label, baselines):
    """``uniform_unstable``: runs (a)-(d) leave the uniform state; (e) stays in it.

    Each run is scored by the rule of :data:`LEAVES_UNIFORM` against random
    configurations at its N.  Verdict: "holds" when all five behave as the
    paper says, "partly" when three or four do, "fails" otherwise.

    Parameters
    ----------
    by_label : dict
        ``"a" .. "e" -> list of measure_run dicts``.
    baselines : dict
        ``N -> uniform_baseline(N, ...)`` for every N among the runs.
    """
    need = ("a", "b", "c", "d", "e")
    missing = [k for k in need if k not in by_label]
    if missing:
        raise ValueError(f"by_label lacks the runs {', '.join(missing)}")
    groups = {k: _check_analyses(by_label[k], k) for k in need}
    ours, err, right, parts = {}, {}, 0, []
    for k, g in groups.items():
        n = int(g[0]["params"].n)
        if n not in baselines:
            raise ValueError(f"baselines lacks N = {n} (run ({k}))")
        s = _stat(g, "uniformity_index")
        leaves = _leaves_uniform(s, baselines[n])
        expected = k != "e"
        right += leaves == expected
        ours[k], err[k] = s["mean"], s["err"]
        word = "leaves" if leaves else "stays"
        paper_word = "leaves" if expected else "stays"
        parts.append(f"({k}) {word}" + ("" if leaves == expected else f" (paper: {paper_word})"))
    verdict = "holds" if right == 5 else "partly" if right >= 3 else "fails"
    base = {n: b["uniformity_index"]["mean"] for n, b in baselines.items()}
    notes = ("; ".join(parts) + f". Leaves: index >= {LEAVES_UNIFORM:g} x that of random "
             "configurations (" + ", ".join(f"N = {n}: {v:.2f}" for n, v in sorted(base.items()))
             + f") and above it by > {AGREE_SIGMA:g} standard errors.")
    return Claim(id="uniform_unstable", claim=PAPER_WORDS["uniform_unstable"],
                 metric="uniformity index: slab-count variance across the 20 slabs over the "
                        "binomial variance of independent uniform centres, mean after the "
                        "transient",
                 paper="(a)-(d) leave the uniform state, (e) stays",
                 ours=ours, error=err, seeds=_min_seeds(*groups.values()), verdict=verdict,
                 notes=notes, settings={k: _settings(g) for k, g in groups.items()},
                 extra={"random_configurations": base})


# ---------------------------------------------------------------------------
# kinematic waves

def volume_fraction(n, box):
    """Volume fraction ``N (4/3) pi a^3 / (Lx Ly Lz)`` of N spheres of radius a = 1."""
    b = [float(x) for x in box]
    return float(n) * (4.0 / 3.0) * math.pi / (b[0] * b[1] * b[2])


def settling_curve(ns=KW_NS, seeds=KW_SEEDS, box=(6.0, 2.0, 80.0), hydro="sd"):
    """Mean settling speed U of uniform random configurations against N.

    Parameters
    ----------
    ns : sequence of int
        Sphere counts.
    seeds : int
        Configurations per N (seeds 0 .. seeds - 1 of
        :func:`sim.placement.random_placement`).
    box : sequence of 3 float
        Cell, a.
    hydro : {"none", "rpy", "sd"}

    Returns
    -------
    dict
        ``ns``, ``phi`` (volume fractions), ``U`` (seeds, len(ns)) array of
        the mean downward terminal velocity ``-<v_t,z>`` (U0), ``U1``
        (one sphere alone in the cell, U0), ``box``, ``hydro``, ``seeds``.
    """
    from sim.hydro import terminal_velocities
    from sim.placement import random_placement

    ns = [int(n) for n in ns]
    if len(ns) < 3 or min(ns) < 1:
        raise ValueError(f"ns must hold at least 3 positive sphere counts, got {ns!r}")
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 2:
        raise ValueError(f"seeds must be an integer >= 2, got {seeds!r}")
    box = tuple(float(b) for b in box)
    u = np.empty((int(seeds), len(ns)))
    for k, n in enumerate(ns):
        for s in range(int(seeds)):
            xz = random_placement(n, box, s)
            pos = np.column_stack([xz[:, 0], np.zeros(n), xz[:, 1]])
            u[s, k] = -float(np.mean(terminal_velocities(pos, box, hydro)[:, 2]))
    one = -float(terminal_velocities(np.array([[box[0] / 2, 0.0, box[2] / 2]]), box,
                                     hydro)[0, 2])
    return {"ns": ns, "phi": [volume_fraction(n, box) for n in ns], "U": u, "U1": one,
            "box": list(box), "hydro": hydro, "seeds": int(seeds)}


def kinematic_wave_speed(phi, u1, n):
    """Kinematic-wave speed of the Richardson-Zaki law, ``d(phi U)/d phi``, U0.

    ``U = u1 (1 - phi)^n`` gives ``c = u1 (1 - phi)^(n - 1) (1 - (n + 1) phi)``
    (Kynch 1952).
    """
    phi = np.asarray(phi, dtype=float)
    return u1 * (1.0 - phi) ** (n - 1.0) * (1.0 - (n + 1.0) * phi)


def fit_settling_curve(curve, dilute_n=KW_DILUTE_N):
    """Richardson-Zaki, dilute-line and quadratic fits of each seed's U(phi).

    Parameters
    ----------
    curve : dict
        :func:`settling_curve`.
    dilute_n : int
        Largest N of the straight-line fit.

    Returns
    -------
    dict
        Per seed arrays ``u1``, ``n`` (Richardson-Zaki ``U = u1 (1 -
        phi)^n``, least squares in log U against log(1 - phi)),
        ``dilute_slope`` (``k`` of ``U = U(0) (1 + k phi)``, comparable
        with Batchelor's -6.55), and ``quad`` (seeds, 3) coefficients of U
        in phi (highest first).
    """
    phi = np.asarray(curve["phi"], dtype=float)
    u = np.asarray(curve["U"], dtype=float)
    if u.ndim != 2 or u.shape[1] != phi.size:
        raise ValueError(f"curve['U'] must have shape (seeds, {phi.size}), got {u.shape}")
    if np.any(u <= 0):
        raise ValueError("curve['U'] must be positive settling speeds for the log fit")
    x = np.log1p(-phi)
    dil = np.asarray(curve["ns"]) <= dilute_n
    if np.count_nonzero(dil) < 2:
        raise ValueError(f"the dilute fit needs at least 2 N <= {dilute_n}")
    rz_n, rz_u1, slope, quad = [], [], [], []
    for row in u:
        b, a = np.polyfit(x, np.log(row), 1)
        rz_n.append(b)
        rz_u1.append(math.exp(a))
        s, i = np.polyfit(phi[dil], row[dil], 1)
        slope.append(s / i)
        quad.append(np.polyfit(phi, row, 2))
    return {"u1": np.asarray(rz_u1), "n": np.asarray(rz_n), "dilute_slope": np.asarray(slope),
            "quad": np.asarray(quad)}


def _number(x):
    """A float from a JSON value (None -> NaN, "inf" -> inf)."""
    if x is None:
        return math.nan
    if isinstance(x, str):
        return {"inf": math.inf, "-inf": -math.inf}.get(x, math.nan)
    return float(x)


def kinematic_wave_record(curve, runs_vc, sweep=None):
    """``kinematic_wave``: U(phi), its fit, c = d(phi U)/d phi, against the runs' V_c.

    Decreasing: the Richardson-Zaki exponent n is positive by more than
    two standard errors over seeds.  Kinematic theory holds for a run when
    its V_c agrees with c at its density (within two combined errors or
    10 % of c, :data:`AGREE_REL`).

    Verdict: "holds" if U decreases and c agrees with V_c of at least one
    run; "partly" if U decreases but no run's V_c agrees; "fails" if U does
    not decrease.

    Parameters
    ----------
    curve : dict
        :func:`settling_curve`.
    runs_vc : dict
        ``label -> list of measure_run dicts`` whose ``V_c`` is compared
        (the runs' N sets their density).
    sweep : dict, optional
        A sweep summary (:func:`granviz.studies.sweep.summarize_sweep`, or
        its ``summary.json``): each cell's V_c (mean and error over its
        seeds) is compared too, as ``sweep_st<St'>_n<N>``.

    Returns
    -------
    Claim
        ``extra``: ``c_n30``, ``c_n15`` (and their errors), ``fit``
        (Richardson-Zaki u1 and n, dilute slope, quadratic), ``U_phi``
        (phi, mean U, error), ``per_run`` (N, phi, V_c, c, agrees, St').
    """
    box = curve["box"]
    fit = fit_settling_curve(curve)
    n_st = seed_stat(fit["n"], "seeds")
    u1_st = seed_stat(fit["u1"], "seeds")
    sl_st = seed_stat(fit["dilute_slope"], "seeds")

    def c_at(n_spheres):
        phi = volume_fraction(n_spheres, box)
        c = kinematic_wave_speed(phi, fit["u1"], fit["n"])
        cq = [np.polyval(q, phi) + phi * np.polyval(np.polyder(q), phi) for q in fit["quad"]]
        return phi, seed_stat(c, "seeds"), seed_stat(cq, "seeds")

    per_run, agree_any = {}, False
    for label, an in runs_vc.items():
        an = _check_analyses(an, f"runs_vc[{label!r}]")
        n_sph = int(an[0]["params"].n)
        phi, c, _ = c_at(n_sph)
        vc = seed_stat([a["V_c"] for a in an], "seeds")
        ok = _agrees(vc["mean"], vc["err"], c["mean"], c["err"])
        agree_any |= ok
        per_run[label] = {"st": an[0]["params"].st, "n": n_sph, "phi": phi,
                          "V_c": vc["mean"], "V_c_err": vc["err"], "c": c["mean"],
                          "c_err": c["err"], "agrees": ok, "seeds": len(an)}
    for cell in (sweep or {}).get("cells", []):
        st, n_sph = _number(cell["st"]), int(cell["n"])
        vc_mean, vc_err = _number(cell["V_c"]["mean"]), _number(cell["V_c"]["err"])
        if not np.isfinite(vc_mean):
            continue  # no moving pattern in this cell
        phi, c, _ = c_at(n_sph)
        ok = _agrees(vc_mean, vc_err, c["mean"], c["err"])
        agree_any |= ok
        per_run[f"sweep_st{st:g}_n{n_sph}"] = {
            "st": st, "n": n_sph, "phi": phi, "V_c": vc_mean, "V_c_err": vc_err,
            "c": c["mean"], "c_err": c["err"], "agrees": ok, "seeds": int(cell["n_seeds"])}
    _, c30, c30q = c_at(30)
    _, c15, c15q = c_at(15)
    decreasing = n_st["mean"] - AGREE_SIGMA * n_st["err"] > 0
    verdict = "holds" if decreasing and agree_any else "partly" if decreasing else "fails"
    held = [k for k, r in per_run.items() if r["agrees"]]
    broke = [k for k, r in per_run.items() if not r["agrees"]]
    lo, hi = RICHARDSON_ZAKI_N
    notes = (f"U decreasing: {'yes' if decreasing else 'no'} (Richardson-Zaki n = "
             f"{n_st['mean']:.2f} +- {n_st['err']:.2f}, against {lo:g}-{hi:g} for unbounded "
             f"suspensions; u1 = {u1_st['mean']:.3f}, one sphere alone: {curve['U1']:.3f}); "
             f"dilute slope {sl_st['mean']:.2f} +- {sl_st['err']:.2f} per unit volume "
             f"fraction against Batchelor's {BATCHELOR_SLOPE:g} (the narrow periodic cell, "
             "whose spheres touch their own y-images, is not an unbounded suspension). "
             f"c agrees with V_c (within {AGREE_SIGMA:g} errors or {100 * AGREE_REL:g} %) "
             f"for: {', '.join(held) or 'none'}; not for: {', '.join(broke) or 'none'} ("
             + "; ".join(f"({k}) St' = {r['st']:g}, N = {r['n']}: V_c {r['V_c']:.3f} +- "
                         f"{r['V_c_err']:.3f}, c {r['c']:.3f}" for k, r in per_run.items())
             + "). "
             "phi is the volume fraction N (4/3) pi a^3 / (Lx Ly Lz).")
    mean_u = np.mean(curve["U"], axis=0)
    err_u = np.std(curve["U"], axis=0, ddof=1) / math.sqrt(curve["U"].shape[0])
    q_mean = np.mean(fit["quad"], axis=0)
    return Claim(
        id="kinematic_wave", claim=PAPER_WORDS["kinematic_wave"],
        metric="U(phi): mean settling speed of uniform random configurations (U0), "
               "Richardson-Zaki exponent n; c = d(phi U)/d phi (U0) against V_c",
        paper="U decreasing in the density (no number given)",
        ours={"rz_n": n_st["mean"], "rz_u1": u1_st["mean"], "dilute_slope": sl_st["mean"],
              "c_n30": c30["mean"], "c_n15": c15["mean"]},
        error={"rz_n": n_st["err"], "rz_u1": u1_st["err"], "dilute_slope": sl_st["err"],
               "c_n30": c30["err"], "c_n15": c15["err"]},
        seeds=int(curve["seeds"]), verdict=verdict, notes=notes,
        settings={"box": list(box), "hydro": curve["hydro"], "ns": list(curve["ns"]),
                  "configurations_per_n": int(curve["seeds"]),
                  "phi": "volume fraction N (4/3) pi a^3 / (Lx Ly Lz)",
                  "dilute_fit_max_n": KW_DILUTE_N},
        extra={"c_n30": c30["mean"], "c_n30_err": c30["err"], "c_n15": c15["mean"],
               "c_n15_err": c15["err"],
               "c_n30_quadratic": c30q["mean"], "c_n15_quadratic": c15q["mean"],
               "fit": {"form": "U = u1 (1 - phi)^n", "u1": u1_st["mean"],
                       "u1_err": u1_st["err"], "n": n_st["mean"], "n_err": n_st["err"],
                       "dilute_slope": sl_st["mean"], "dilute_slope_err": sl_st["err"],
                       "quadratic": q_mean.tolist(), "batchelor_slope": BATCHELOR_SLOPE,
                       "richardson_zaki_n": list(RICHARDSON_ZAKI_N)},
               "U_phi": {"phi": list(curve["phi"]), "ns": list(curve["ns"]),
                         "U": mean_u.tolist(), "U_err": err_u.tolist(),
                         "U_one_sphere": curve["U1"]},
               "per_run": per_run})


# ---------------------------------------------------------------------------
# the runs

#: Runs (labels of :func:`plan_claim_runs`) each claim that runs now needs.
CLAIM_RUNS = {
    "a_frozen_exact": ("a",),
    "a_frozen_paper": tuple(f"a_paper_dt{dt:g}" for dt in PAPER_DT_SCAN),
    "bc_broad": ("a", "b", "c"),
    "d_unsteady": ("b", "d"),
    "wall_larger_st": ("wall_st10", "b", "st30", "c", "st300", "st1000"),
    "uniform_unstable": ("a", "b", "c", "d", "e"),
    "kinematic_wave": ("a", "b", "c", "d"),
    "n60_frozen": ("d", "b", "n45_st10", "n60_st10", "n60_st0"),
    "restitution": ("b", "c", "b_wet", "c_wet"),
}


def _claims_list(claims):
    if claims is None:
        return list(CLAIM_RUNS)
    claims = [claims] if isinstance(claims, str) else list(claims)
    bad = [c for c in claims if c not in CLAIM_RUNS]
    if bad or not claims:
        raise ValueError(f"claims must be among {', '.join(CLAIM_RUNS)}, got "
                         f"{', '.join(map(str, bad)) or 'none'}")
    return [c for c in CLAIM_RUNS if c in claims]


def plan_claim_runs(out_dir, seeds=3, hydro="sd", dt=None, first_seed=0, claims=None):
    """The runs of the claims that run with the exact model.

    Runs (a)-(e) are :func:`granviz.paper.table1.plan_runs` (the same files
    as ``granviz reproduce``, so they are shared); the wall claim adds St' =
    30, 300, 1000 at N = 30 without a wall (labels ``st30`` ...) and St' =
    10 with the wall (``wall_st10``); the paper-stepping scan is run (a)
    with ``contact="paper"`` at each dt of :data:`PAPER_DT_SCAN` (labels
    ``a_paper_dt<dt>``; ``dt`` does not apply to them), to be sampled every
    :data:`PAPER_DT_SAMPLE` (:func:`run_claims`).

    Parameters
    ----------
    out_dir : str or os.PathLike
    seeds : int
    hydro : {"none", "rpy", "sd"}
    dt : float, optional
    first_seed : int
    claims : sequence of str, optional
        Only the runs these claims need (:data:`CLAIM_RUNS`; default all).

    Returns
    -------
    dict
        ``label -> list of RunSpec``.
    """
    wanted = {lab for c in _claims_list(claims) for lab in CLAIM_RUNS[c]}
    from sim import SimParams

    from granviz.paper.table1 import plan_runs, rest_tag
    from granviz.runs.campaign import RunSpec

    out_dir = os.fspath(out_dir)
    specs = {}
    for s in plan_runs(out_dir, runs="abcde", seeds=seeds, hydro=hydro, dt=dt,
                       first_seed=first_seed):
        specs.setdefault(s.label, []).append(s)
    extra = {f"st{st:g}": dict(st=st, n=30) for st in WALL_ST_SCAN if st not in (10.0, 100.0)}
    extra["wall_st10"] = dict(st=10.0, n=30, wall=True)
    over = {"hydro": hydro} | ({} if dt is None else {"dt": dt})
    extra.update({f"a_paper_dt{d:g}": dict(st=0.0, n=30, dt=d, contact="paper")
                  for d in PAPER_DT_SCAN})
    # N = 45 and 60 at St' = 10 (N = 15 and 30 are runs (d) and (b)), and St' = 0 at N = 60
    extra.update({"n45_st10": dict(st=10.0, n=45), "n60_st10": dict(st=10.0, n=60),
                  "n60_st0": dict(st=0.0, n=60)})
    # runs (b) and (c) with the wet restitution (their elastic twins are (b) and (c))
    extra.update({f"{lab}_wet": dict(st=SimParams.preset(lab).st, n=SimParams.preset(lab).n,
                                     restitution="wet") for lab in "bc"})
    for label, kw in extra.items():
        for seed in range(int(first_seed), int(first_seed) + int(seeds)):
            p = SimParams(seed=seed, **({**over, **kw}))
            name = f"{label.split('_dt')[0]}_{p.hydro}_dt{p.dt:g}{rest_tag(p)}_seed{seed}.h5"
            specs.setdefault(label, []).append(RunSpec(label, seed, p,
                                                       os.path.join(out_dir, name)))
    return {k: v for k, v in specs.items() if k in wanted}


def _measure_window(t_end):
    """Start of the measured window: after the transient allowance, or half the run."""
    from granviz.paper.table1 import TRANSIENT_ALLOWANCE
    return TRANSIENT_ALLOWANCE if t_end >= 2 * TRANSIENT_ALLOWANCE else 0.5 * t_end


def _is_st_label(label):
    """Whether a run label is one of the wall claim's St' scan (``st<St'>``)."""
    try:
        float(label[2:])
    except ValueError:
        return False
    return label.startswith("st")


def build_records(specs, t_end, curve, baseline_seeds=64, sweep=None):
    """Measure the finished runs of :func:`plan_claim_runs` and build the records.

    Every claim whose runs (:data:`CLAIM_RUNS`) are all in ``specs`` gets
    its record, in the order of :data:`CLAIM_RUNS`.

    Parameters
    ----------
    specs : dict
        ``label -> list of RunSpec`` with complete files.
    t_end : float
        Run length, a/U0 (sets the measured window, see :func:`run_claims`).
    curve : dict
        :func:`settling_curve`.
    baseline_seeds : int
        Random configurations of :func:`uniform_baseline`.
    sweep : dict, optional
        Sweep summary for :func:`kinematic_wave_record`.

    Returns
    -------
    records : list of Claim
    analyses : dict
        ``label -> list of measure_run dicts``.
    """
    from granviz.runs.measures import measure_run

    t0 = _measure_window(float(t_end))
    an = {label: [measure_run(s.path, t_start=t0) for s in group]
          for label, group in specs.items()}
    box = next(iter(an.values()))[0]["params"].box
    baselines = {n: uniform_baseline(n, box, baseline_seeds)
                 for n in sorted({int(g[0]["params"].n) for g in an.values()})}

    def have(cid):
        return all(lab in an for lab in CLAIM_RUNS[cid])

    records = []
    if have("a_frozen_exact"):
        records.append(a_frozen_exact_record(an["a"]))
    if have("a_frozen_paper"):
        scan = a_frozen_paper_records({float(lab[len("a_paper_dt"):]): an[lab]
                                       for lab in CLAIM_RUNS["a_frozen_paper"]})
        records.append(a_frozen_paper_record(scan))
        records.extend(scan)
    if have("bc_broad"):
        records.append(bc_broad_record(an["a"], an["b"], an["c"], baselines[30]))
    if have("n60_frozen"):
        by_n = {15: an["d"], 30: an["b"], 45: an["n45_st10"], 60: an["n60_st10"]}
        records.append(n60_frozen_record(by_n, st0=an["n60_st0"]))
    if have("d_unsteady"):
        records.append(d_unsteady_record(an["d"], an["b"],
                                         baselines[int(an["d"][0]["params"].n)]))
    if have("wall_larger_st"):
        scan = {10.0: an["b"], 100.0: an["c"]}
        scan.update({float(k[2:]): g for k, g in an.items() if _is_st_label(k)})
        records.append(wall_larger_st_record(an["wall_st10"], scan))
    if have("uniform_unstable"):
        records.append(uniform_unstable_record({k: an[k] for k in "abcde"}, baselines))
    if have("restitution"):
        from granviz.paper.restitution import records as restitution_records
        from granviz.paper.table2 import analyze_run
        t2 = {(lab, rule): [analyze_run(s.path) for s in specs[lab + suffix]]
              for lab in "bc" for rule, suffix in (("elastic", ""), ("wet", "_wet"))}
        records.extend(Claim(**r) for r in restitution_records(t2))
    vc_runs = {k: g for k, g in an.items() if k in "abcd" or _is_st_label(k)}
    if vc_runs:
        records.append(kinematic_wave_record(curve, vc_runs, sweep=sweep))
    return records, an


# ---------------------------------------------------------------------------
# output

def _fmt(x, spec=".3g"):
    if x is None:
        return "n/a"
    if isinstance(x, str):
        return x
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    return "n/a" if math.isnan(v) else ("inf" if math.isinf(v) else format(v, spec))


def _value_text(ours, err):
    if isinstance(ours, dict):
        e = err if isinstance(err, dict) else {}
        return "; ".join(f"{k}: {_value_text(v, e.get(k))}" for k, v in ours.items())
    s = _fmt(ours)
    if err is not None and not isinstance(err, str) and np.isfinite(float(err)):
        s += " ± " + _fmt(err, ".2g")
    return s


def _paper_text(p):
    if isinstance(p, dict):
        return "; ".join(f"{k}: {v}" for k, v in p.items())
    return _fmt(p)


def _as_dicts(records):
    return [r.to_dict() if isinstance(r, Claim) else json_safe(r) for r in records]


def claims_markdown(records):
    """The claims table as Markdown: id, verdict, ours +- error, paper, then the notes."""
    recs = _as_dicts(records)
    out = ["### The paper's claims, measured\n",
           "| id | verdict | paper | ours ± error (seeds) |", "|---|---|---|---|"]
    for r in recs:
        out.append(f"| `{r['id']}` | **{r['verdict']}** | {_paper_text(r['paper'])} | "
                   f"{_value_text(r['ours'], r['error'])} ({r['seeds']}) |")
    out.append("")
    for r in recs:
        out.append(f"- `{r['id']}`: \"{r['claim']}\" Metric: {r['metric']}. {r['notes']}")
    return "\n".join(out) + "\n"


def claims_figures(records, analyses=None):
    """PNG bytes of the claims' figures.

    ``"kinematic_wave"``: U(phi) of random configurations with the
    Richardson-Zaki fit, Batchelor's dilute line from the fitted u1, c(phi),
    and the runs' V_c at their density.  ``"measures"``: largest-cluster
    fraction, internal motion, uniformity index and density correlation
    length of every run (mean +- standard error over seeds), when
    ``analyses`` (``label -> measure_run list``) is given.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from granviz.render.figures import fig_to_png_bytes

    recs = {r["id"]: r for r in _as_dicts(records)}
    out = {}
    kw = recs.get("kinematic_wave")
    if kw is not None:
        fig = Figure(figsize=(7.0, 4.6), dpi=100, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        u = kw["U_phi"]
        phi = np.asarray(u["phi"], float)
        ax.errorbar(phi, u["U"], yerr=u["U_err"], fmt="o", ms=4, color="k",
                    label="U(phi), random configurations")
        f = kw["fit"]
        grid = np.linspace(0.0, phi.max() * 1.05, 200)
        ax.plot(grid, f["u1"] * (1 - grid) ** f["n"], "k-",
                label=f"Richardson-Zaki fit, n = {f['n']:.2f}")
        ax.plot(grid, f["u1"] * (1 + BATCHELOR_SLOPE * grid), "k:",
                label="Batchelor u1 (1 - 6.55 phi)")
        ax.plot(grid, kinematic_wave_speed(grid, f["u1"], f["n"]), "C0--",
                label="c = d(phi U)/d phi")
        for k, r in kw["per_run"].items():
            if r["V_c"] is not None:
                ax.errorbar([r["phi"]], [r["V_c"]], yerr=[r["V_c_err"] or 0.0], fmt="s",
                            ms=5, label=f"V_c ({k}), St' = {_fmt(r['st'], 'g')}")
        ax.set_ylim(0.0, None)
        ax.set_xlabel("volume fraction phi")
        ax.set_ylabel("speed (U0)")
        ax.legend(fontsize=7, ncol=2)
        out["kinematic_wave"] = fig_to_png_bytes(fig)
    if analyses:
        fig = Figure(figsize=(9.0, 5.0), dpi=100, layout="constrained")
        FigureCanvasAgg(fig)
        labels = list(analyses)
        keys = (("largest_cluster_fraction", "largest-cluster fraction"),
                ("internal_motion", "internal motion / V-bar"),
                ("uniformity_index", "uniformity index"),
                ("density_correlation_length", "density correlation length (a)"))
        for i, (key, name) in enumerate(keys):
            ax = fig.add_subplot(2, 2, i + 1)
            st = [_stat(analyses[k], key) for k in labels]
            ax.bar(range(len(labels)), [s["mean"] for s in st],
                   yerr=[0.0 if not np.isfinite(s["err"]) else s["err"] for s in st],
                   color="0.6", capsize=3)
            ax.set_xticks(range(len(labels)), labels, fontsize=7, rotation=30)
            ax.set_title(name, fontsize=9)
        out["measures"] = fig_to_png_bytes(fig)
    return out


_CAPTIONS = {
    "kinematic_wave": "Mean settling speed U of uniform random configurations against the "
                      "volume fraction (mean and standard error over configurations), its "
                      "Richardson-Zaki fit, Batchelor's dilute slope, the kinematic-wave "
                      "speed c = d(phi U)/d phi and the pattern speed V_c of the runs.",
    "measures": "The cluster measures of every run (mean and standard error over seeds, "
                "after the transient).",
}


def claims_html(records, figures=None):
    """The "Claims" section of report.html (one ``<section id='claims'>``).

    Parameters
    ----------
    records : list of Claim or dict
    figures : dict, optional
        ``name -> PNG bytes`` (:func:`claims_figures`), embedded as data URIs.

    Returns
    -------
    str
        HTML without external references.
    """
    import html

    from granviz.render.figures import png_to_data_uri

    e = html.escape
    recs = _as_dicts(records)
    rows = "".join(
        f"<tr><td class=l><code>{e(r['id'])}</code></td><td class=l><b>{e(r['verdict'])}"
        f"</b></td><td class=l>{e(_paper_text(r['paper']))}</td><td class=l>"
        f"{e(_value_text(r['ours'], r['error']))}</td><td>{e(str(r['seeds']))}</td></tr>"
        for r in recs)
    parts = ["<section id='claims'>", "<h2>Claims</h2>",
             "<p>The paper's statements beyond Table II, each measured; errors are "
             "standard errors over seeds; each verdict follows the rule in the notes.</p>",
             "<table><thead><tr><th>id</th><th>verdict</th><th>paper</th>"
             f"<th>ours ± error</th><th>seeds</th></tr></thead><tbody>{rows}</tbody></table>",
             "<ul>" + "".join(f"<li><code>{e(r['id'])}</code>: <i>&ldquo;{e(r['claim'])}"
                              f"&rdquo;</i> {e(r['notes'])}</li>" for r in recs) + "</ul>"]
    for name, png in (figures or {}).items():
        parts.append(f"<figure><img alt='{e(name)}' src='{png_to_data_uri(png)}'>"
                     f"<figcaption class=note>{e(_CAPTIONS.get(name, name))}</figcaption>"
                     "</figure>")
    parts.append("</section>")
    return "\n".join(parts)


def write_claims(records, out_dir, commands=None):
    """Write ``claims.json`` (a list of records) and ``claims.md`` into ``out_dir``.

    Returns
    -------
    dict
        ``json`` and ``md``: the paths.
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    recs = _as_dicts(records)
    for r in recs:
        if r["verdict"] not in VERDICTS:
            raise ValueError(f"record {r['id']!r} has verdict {r['verdict']!r}")
    paths = {"json": os.path.join(out_dir, "claims.json"),
             "md": os.path.join(out_dir, "claims.md")}
    text = json.dumps(recs, indent=1, allow_nan=False)
    md = claims_markdown(recs)
    if commands:
        md += "\nCommands:\n\n" + "\n".join(f"    {c}" for c in commands) + "\n"
    for key, data in (("json", text + "\n"), ("md", md)):
        tmp = paths[key] + ".tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(data)
        os.replace(tmp, paths[key])
    return paths


def run_claims(out_dir, seeds=3, t_end=None, workers=2, hydro="sd", dt=None, progress=True,
               kw_ns=KW_NS, kw_seeds=KW_SEEDS, commands=None, claims=None, sweep=None):
    """Run the claims' runs (finished files skipped, interrupted ones resumed) and write them.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Directory of the run files, ``claims.json`` and ``claims.md``.
    seeds : int
        Seeds per run (>= 3 for the claims' error bars; fewer are refused).
    t_end : float, optional
        Run length, a/U0 (default that of ``granviz reproduce``).  The
        measures use the samples after the transient allowance, or the
        second half of a run shorter than twice that.
    workers : int
        Parallel processes.
    hydro : {"none", "rpy", "sd"}
        Hydrodynamics of the runs; the settling curve is always "sd".
    dt : float, optional
        Time step of the exact-model runs, a/U0 (the paper-stepping scan
        steps at each dt of :data:`PAPER_DT_SCAN`).
    progress : bool
        One progress bar over all runs.
    kw_ns, kw_seeds :
        Sphere counts and configurations of the settling curve.
    commands : list of str, optional
        Command lines written under claims.md.
    claims : sequence of str, optional
        Only these claims (ids of :data:`CLAIM_RUNS`) and their runs;
        default all that run now.
    sweep : dict, optional
        A sweep summary whose V_c the kinematic-wave record compares too
        (:func:`kinematic_wave_record`).

    Returns
    -------
    dict
        ``records`` (list of Claim), ``paths`` (json, md), ``html`` (the
        report section), ``results`` (:func:`granviz.runs.campaign.run_all`),
        ``analyses``.
    """
    from granviz.paper.table1 import DEFAULT_T_END
    from granviz.runs.campaign import run_all

    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 3:
        raise ValueError(f"seeds must be an integer >= 3 (each claim's error is over seeds), "
                         f"got {seeds!r}")
    t_end = DEFAULT_T_END if t_end is None else float(t_end)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be a positive time, got {t_end!r}")
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    specs = plan_claim_runs(out_dir, seeds=seeds, hydro=hydro, dt=dt, claims=claims)
    flat = [s for g in specs.values() for s in g]
    paper = [s for s in flat if s.params.contact == "paper"]
    exact = [s for s in flat if s.params.contact != "paper"]
    results = run_all(exact, t_end, workers=workers, progress=progress) if exact else {}
    if paper:  # sampled every PAPER_DT_SAMPLE: 0.3 is no multiple of every dt of the scan
        results.update(run_all(paper, t_end, workers=workers, progress=progress,
                               dt_sample=PAPER_DT_SAMPLE))
    curve = settling_curve(kw_ns, kw_seeds, box=flat[0].params.box, hydro="sd")
    records, analyses = build_records(specs, t_end, curve, sweep=sweep)
    paths = write_claims(records, out_dir, commands=commands)
    figures = claims_figures(records, analyses)
    for name, png in figures.items():
        with open(os.path.join(out_dir, f"claims_{name}.png") + ".tmp", "wb") as fh:
            fh.write(png)
        os.replace(os.path.join(out_dir, f"claims_{name}.png") + ".tmp",
                   os.path.join(out_dir, f"claims_{name}.png"))
    return {"records": records, "paths": paths, "html": claims_html(records, figures),
            "results": results, "analyses": analyses, "curve": curve}
