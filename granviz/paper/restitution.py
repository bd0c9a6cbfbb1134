"""V_c and alpha of paper runs (b) and (c) with the elastic and the wet contact rule.

Runs (b) (St' = 10) and (c) (St' = 100) at the paper's settings, once with
``SimParams(restitution="elastic")`` (Ichiki 1995) and once with "wet",
e = exp(-35 / St_impact) (Legendre et al. 2006), several seeds each; the
result is one claims record per run: {"id", "claim", "metric", "paper",
"ours", "error", "seeds", "verdict", "notes"}, with the seed means of V_c
and alpha for each rule, their standard errors over the seeds, and the
wet-minus-elastic differences.
"""

from __future__ import annotations

import math
import os

import numpy as np

RULES = ("elastic", "wet")
RUNS = ("b", "c")


def plan(out_dir, runs=RUNS, seeds=3, hydro="sd", rules=RULES, rest_speed=None):
    """RunSpecs of every run x rule x seed, files ``<run>_<rule>_seed<k>.h5`` in out_dir.

    Both rules rest at ``rest_speed`` (default: SimParams' own).
    """
    from sim import SimParams

    from granviz.runs.campaign import RunSpec

    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ValueError(f"seeds must be a positive integer, got {seeds!r}")
    specs = []
    for label in runs:
        for rule in rules:
            for seed in range(int(seeds)):
                over = {} if rest_speed is None else {"rest_speed": rest_speed}
                p = SimParams.preset(label, seed=seed, hydro=hydro, restitution=rule, **over)
                path = os.path.join(os.fspath(out_dir), f"{label}_{rule}_{hydro}_seed{seed}.h5")
                specs.append(RunSpec(f"{label}_{rule}", seed, p, path))
    return specs


def _mean_err(values):
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan
    err = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size >= 2 else math.nan
    return float(v.mean()), err


def _settings_of(results):
    """Run settings of one group of analysed runs (for the record's ``settings``)."""
    out = {}
    for r in results:
        p = r.get("params") if isinstance(r, dict) else None
        if p is not None:
            d = p.to_dict() if hasattr(p, "to_dict") else dict(p)
            out = {k: d[k] for k in ("st", "n", "box", "hydro", "dt", "restitution",
                                     "rest_speed") if k in d}
            break
    # file names only: a record goes into the repository's assets, and the
    # directory it was run in is the user's, not the result's
    out["files"] = [os.path.basename(os.fspath(r["path"])) for r in results
                    if isinstance(r, dict) and r.get("path")]
    return out


def records(analyses, runs=RUNS, seeds=None):
    """Claims records from ``{(run, rule): [analysis per seed]}``.

    ``analysis`` dicts hold at least ``V_c`` and ``alpha``
    (:func:`granviz.paper.table2.analyze_run`). The verdict says whether the
    wet rule moves V_c or alpha by more than twice the combined error.
    """
    from granviz.paper.table1 import PAPER_ALPHA_ERR, PAPER_TABLE2

    out = []
    for label in runs:
        ours, error = {}, {}
        for rule in RULES:
            res = analyses[(label, rule)]
            for q in ("V_c", "alpha"):
                m, e = _mean_err([r[q] for r in res])
                ours[f"{q}_{rule}"] = m
                error[f"{q}_{rule}"] = e
        moved = []
        for q in ("V_c", "alpha"):
            d = ours[f"{q}_wet"] - ours[f"{q}_elastic"]
            e = math.hypot(error[f"{q}_wet"], error[f"{q}_elastic"])
            ours[f"{q}_wet_minus_elastic"] = d
            error[f"{q}_wet_minus_elastic"] = e
            if math.isfinite(e) and abs(d) > 2.0 * e:
                moved.append(q)
        n = min(len(analyses[(label, r)]) for r in RULES) if seeds is None else seeds
        paper = {"V_c": PAPER_TABLE2[label]["V_c"], "alpha": PAPER_TABLE2[label]["alpha"],
                 "alpha_err": PAPER_ALPHA_ERR}
        out.append({
            "id": f"restitution_{label}",
            "claim": f"run ({label}): V_c and alpha with the paper's elastic contacts and with "
                     f"the wet restitution e = exp(-35 / St_impact)",
            "metric": "V_c (U0) and alpha, mean over seeds; error: standard error over seeds",
            "paper": paper, "ours": ours, "error": error, "seeds": int(n),
            # the claim: run (label)'s V_c and alpha do not hang on the contact rule
            "verdict": "holds" if not moved else "partly" if len(moved) == 1 else "fails",
            "notes": ("the wet rule moves " + " and ".join(moved) + " beyond 2 combined errors"
                      if moved else "the wet rule moves neither beyond 2 combined errors")
                     + "; elastic is the paper's rule, wet (Legendre et al. 2006, Gondret et "
                     "al. 2002) is not in the paper; both at the default resting threshold",
            "settings": {rule: _settings_of(analyses[(label, rule)]) for rule in RULES},
        })
    return out


def compare(out_dir, runs=RUNS, seeds=3, t_end=None, hydro="sd", workers=2, progress=True):
    """Run (or resume) every run x rule x seed and return the claims records."""
    from granviz.paper.table2 import analyze_run
    from granviz.runs.campaign import run_all

    specs = plan(out_dir, runs=runs, seeds=seeds, hydro=hydro)
    os.makedirs(os.fspath(out_dir), exist_ok=True)
    from granviz.paper.table1 import DEFAULT_T_END
    t_end = DEFAULT_T_END if t_end is None else float(t_end)
    run_all(specs, t_end, workers=workers, progress=progress)
    analyses = {}
    for s in specs:
        label, rule = s.label.split("_")
        analyses.setdefault((label, rule), []).append(analyze_run(s.path))
    return records(analyses, runs=runs, seeds=seeds)
