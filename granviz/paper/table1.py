"""The paper's numbers and runs: Table I (the runs) and Table II (the results).

K. Ichiki, *Hydrodynamic effects in density waves of granular flows*
(adap-org/9505004, 1995). Table I: runs (a)-(e), N spheres in a 6 x 2 x 80
cell (the presets are :data:`sim.PRESETS`); Table II: V_c, V-bar, f_c/f0,
f_s/f0 and alpha of runs (b), (c), (d) (:data:`PAPER_TABLE2`).

Run length
----------
The paper shows the first 6000 a/U0 of each run (Fig. 1) and computes the
spectrum over "the last 16384" samples (sec. 3), which at the sampling
interval 0.3 a/U0 is 4915.2 a/U0. The spectrum must not contain the
transient from the random initial state to the clustered state
(:func:`granviz.paper.table2.transient_time` measures it on every run and
the report compares it with the start of the spectral record). The default
length :data:`DEFAULT_T_END` is ``TRANSIENT_ALLOWANCE + 4915.2`` rounded up
to a whole flush interval, and at least 6000.
"""

from __future__ import annotations

import math
import os

import numpy as np

from granviz.analysis.spectra import N_LAST
from granviz.runs.campaign import RunSpec
from granviz.runs.sampling import DT_SAMPLE

__all__ = ["PAPER_TABLE2", "PAPER_ALPHA_ERR", "RUN_LABELS", "QUANTITIES", "N_LAST",
           "KYMO_T_MAX", "TRANSIENT_ALLOWANCE", "DEFAULT_T_END", "default_t_end",
           "parse_runs", "plan_runs"]

#: Table II of Ichiki (1995): V_c, V-bar in U0; f_c, f_s in units of f0.
PAPER_TABLE2 = {
    "b": {"V_c": 0.12, "V_bar": 0.28, "f_c_over_f0": 8.0, "f_s_over_f0": 350.0,
          "alpha": -1.47},
    "c": {"V_c": 0.21, "V_bar": 0.31, "f_c_over_f0": 13.0, "f_s_over_f0": 380.0,
          "alpha": -1.40},
    "d": {"V_c": 0.18, "V_bar": 0.43, "f_c_over_f0": 11.0, "f_s_over_f0": 510.0,
          "alpha": -1.32},
}


#: The paper's error of alpha, "+- 3 x 10^-2" for every run (Table II).
PAPER_ALPHA_ERR = 0.03


#: Table I runs, in the paper's order.
RUN_LABELS = ("a", "b", "c", "d", "e")


#: Table II columns, in order.
QUANTITIES = ("V_c", "V_bar", "f_c_over_f0", "f_s_over_f0", "alpha")




#: Length of the Fig. 1 kymographs, a/U0 ("the first 6000 scaled time").
KYMO_T_MAX = 6000.0


#: Allowance for the initial transient, a/U0.  Measured with
#: :func:`granviz.paper.table2.transient_time` on runs (a)-(e) at hydro="sd" (3 seeds of 6420 a/U0
#: at dt = 0.05 and 5 seeds of 7920 at dt = 0.1): the largest was 1040 a/U0
#: (run (c), St' = 100, whose clusters grow slowly; (b) up to 660, (a), (d),
#: (e) up to 410), so 3000 leaves a margin of about 3.  Every reproduction
#: measures it again and the report says if a transient reaches into the
#: spectral record.
TRANSIENT_ALLOWANCE = 3000.0


#: Run lengths are rounded up to a multiple of this, a/U0.
T_END_STEP = 30.0


def default_t_end(transient=TRANSIENT_ALLOWANCE, n_last=N_LAST, dt_sample=DT_SAMPLE):
    """Run length: the transient plus the spectral record, at least 6000 a/U0.

    Returns ``max(6000, transient + n_last * dt_sample)`` rounded up to a
    multiple of :data:`T_END_STEP`, in a/U0.
    """
    t = max(KYMO_T_MAX, float(transient) + n_last * dt_sample)
    return math.ceil(t / T_END_STEP - 1e-9) * T_END_STEP


#: Default run length of ``granviz reproduce``, a/U0 (7920 = 3000 + 4915.2, rounded up).
DEFAULT_T_END = default_t_end()


def parse_runs(runs):
    """The paper runs named by ``runs`` ("a,b", "abc" or a list), in the paper's order."""
    if isinstance(runs, str):
        runs = [r for r in runs.replace(",", " ").split() if r]
    runs = [str(r).strip().lower() for r in runs]
    # "abc" is shorthand for a, b, c
    runs = [c for r in runs for c in (r if len(r) > 1 and set(r) <= set(RUN_LABELS) else [r])]
    if not runs:
        raise ValueError("runs must name at least one of the paper's runs a, b, c, d, e")
    bad = [r for r in runs if r not in RUN_LABELS]
    if bad:
        raise ValueError(f"runs must be among {', '.join(RUN_LABELS)}, got {', '.join(bad)}")
    return [r for r in RUN_LABELS if r in runs]  # paper order, no duplicates


def rest_tag(params):
    """The resting part of a run file's name: ``_rest<rest_speed>``, then
    ``_ov<rest_overlap>`` where rests are deferred, where resting is on (finite
    St' > 0 and rest_speed > 0); else ""."""
    if not (params.rest_speed > 0 and 0.0 < params.st < math.inf):
        return ""
    ov = f"_ov{params.rest_overlap:g}" if params.rest_overlap > 0 else ""
    return f"_rest{params.rest_speed:g}{ov}"


def plan_runs(out_dir, runs=RUN_LABELS, seeds=3, hydro="sd", dt=None, first_seed=0,
              rest_speed=None, rest_overlap=None):
    """The paper's runs at Table I settings, ``seeds`` seeds each.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Directory of the run files.
    runs : str or sequence of str
        Paper runs among "a".."e" (``"a,b,c"`` or ``["a", "b"]``).
    seeds : int
        Seeds per run (>= 1); seeds ``first_seed .. first_seed + seeds - 1``.
    hydro : {"none", "rpy", "sd"}
        Hydrodynamic level (the paper's is "sd").
    dt : float, optional
        Time step, a/U0 (default: SimParams' own); must divide 0.3.
    first_seed : int
    rest_speed : float, optional
        Resting threshold, U0 (default: SimParams' own; see
        :class:`sim.SimParams`).
    rest_overlap : float, optional
        Overlap of a deferred rest, a (default: SimParams' own).

    Returns
    -------
    list of RunSpec
        Files ``<out_dir>/<label>_<hydro>_dt<dt>_seed<seed>.h5``, with
        :func:`rest_tag` before ``_seed``.
    """
    from sim import SimParams

    labels = parse_runs(runs)
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ValueError(f"seeds must be a positive integer, got {seeds!r}")
    over = {"hydro": hydro}
    if dt is not None:
        over["dt"] = dt
    if rest_speed is not None:
        over["rest_speed"] = rest_speed
    if rest_overlap is not None:
        over["rest_overlap"] = rest_overlap
    out_dir = os.fspath(out_dir)
    specs = []
    for label in labels:
        for seed in range(int(first_seed), int(first_seed) + int(seeds)):
            params = SimParams.preset(label, seed=seed, **over)
            # dt and the resting rule are in the name so that a changed
            # default never meets an old file
            name = f"{label}_{params.hydro}_dt{params.dt:g}{rest_tag(params)}_seed{seed}.h5"
            specs.append(RunSpec(label, seed, params, os.path.join(out_dir, name)))
    return specs
