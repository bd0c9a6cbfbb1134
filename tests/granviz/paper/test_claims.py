"""Tests of granviz.paper.claims: records, verdict rules, the settling curve, the command."""

import base64
import json
import math
import os
import re

import numpy as np
import pytest

from sim import SimParams

from granviz.paper.claims import (BATCHELOR_SLOPE, LEAVES_UNIFORM, PAPER_WORDS, VERDICTS, Claim,
                                  a_frozen_exact_record, a_frozen_paper_record,
                                  a_frozen_paper_records,
                                  bc_broad_record, claims_html, claims_markdown,
                                  d_unsteady_record, fit_settling_curve, frozen_verdict,
                                  kinematic_wave_record, kinematic_wave_speed,
                                  n60_frozen_record, settling_curve, uniform_unstable_record,
                                  volume_fraction, wall_larger_st_record, write_claims)

PAPER_SOURCE_WORDS = [
    # fragments of the paper's sentences (Ichiki 1995), as they stand in its text
    "one sharp cluster are formed", "density waves seem to be unstable though they are observed",
    "the wall enhances the horizontal motions and the collisional effects",
    "uniform state is unstable in all case", "decreasing function of the density",
    "particles are almost frozen in cluster like in the case of St'=0",
]


def analysis(seed=0, st=0.0, n=30, wall=False, spread=0.0, **values):
    """A synthetic measure_run result: the given values, plus seed-to-seed spread."""
    base = {"largest_cluster_fraction": 0.9, "internal_motion": 0.05,
            "cluster_lifetime": math.inf, "cluster_lifetime_lower_bound": 2400.0,
            "horizontal_velocity_variance": 0.01, "collision_rate": 0.05,
            "uniformity_index": 2.0, "density_correlation_length": 5.0, "V_c": 0.1,
            "pattern_persistence": 500.0,
            "overlap": {"max": 0.0, "mean": 0.0, "n": 0, "edges": [1e-3, 1e-2, 1e-1],
                        "counts": [0, 0]},
            "overlap_steps": {"max": 0.0, "median": 0.0, "n": 0, "edges": [1e-3, 1e-2, 1e-1],
                              "counts": [0, 0]}}
    base.update(values)
    for k in ("largest_cluster_fraction", "internal_motion", "horizontal_velocity_variance",
              "collision_rate", "uniformity_index", "density_correlation_length", "V_c",
              "pattern_persistence"):
        if np.isfinite(base[k]):
            base[k] = base[k] * (1.0 + spread * (seed - 1))
    base.update(params=SimParams(st=st, n=n, wall=wall, seed=seed), path=f"run_seed{seed}.h5",
                t_start=3000.0, t_last=7920.0, dt_frame=15.0, contact="exact")
    return base


def seeds(k=3, **kw):
    return [analysis(seed=s, **kw) for s in range(k)]


BASE30 = {"uniformity_index": {"mean": 0.5, "err": 0.01}, "n": 30}
BASE15 = {"uniformity_index": {"mean": 0.75, "err": 0.01}, "n": 15}


# ---------------------------------------------------------------------------
# the record

def test_claim_record_fields_and_validation():
    c = Claim(id="x", claim="words", metric="m", paper=1.0, ours=float("nan"), error=0.1,
              seeds=3, verdict="holds", notes="", settings={"st": math.inf}, dt=0.1,
              extra={"c_n30": 0.2})
    d = c.to_dict()
    assert set(d) == {"id", "claim", "metric", "paper", "ours", "error", "seeds", "verdict",
                      "notes", "settings", "dt", "c_n30"}
    assert d["ours"] is None and d["settings"]["st"] == "inf"  # strict JSON
    json.dumps(d, allow_nan=False)
    assert "dt" not in Claim(**{**c.__dict__, "dt": None}).to_dict()
    with pytest.raises(ValueError, match="verdict must be one of"):
        Claim(**{**c.__dict__, "verdict": "maybe"})
    with pytest.raises(ValueError, match="would replace"):
        Claim(**{**c.__dict__, "extra": {"ours": 1}}).to_dict()


def test_claims_quote_the_paper():
    for fragment in PAPER_SOURCE_WORDS:
        assert any(fragment in w for w in PAPER_WORDS.values()), fragment


# ---------------------------------------------------------------------------
# verdict rules on synthetic analyses

@pytest.mark.parametrize("fraction, motion, persists, verdict", [
    (0.95, 0.02, True, "holds"),
    (0.95, 0.5, True, "partly"),       # one lasting cluster, but not frozen
    (0.3, 0.02, True, "partly"),       # lasting but not one cluster
    (0.95, 0.02, False, "partly"),
    (0.3, 0.02, False, "fails"),       # a small frozen group is no frozen cluster
])
def test_frozen_verdict(fraction, motion, persists, verdict):
    assert frozen_verdict(fraction, motion, persists)[0] == verdict


def test_a_frozen_exact_record_from_seeds():
    rec = a_frozen_exact_record(seeds(largest_cluster_fraction=0.9, internal_motion=0.05,
                                      spread=0.1))
    assert rec.verdict == "holds" and rec.seeds == 3
    assert rec.ours["largest_cluster_fraction"] == pytest.approx(0.9)
    # standard error over seeds: values 0.81, 0.9, 0.99 -> std 0.09, SE 0.09/sqrt 3
    assert rec.error["largest_cluster_fraction"] == pytest.approx(0.09 / math.sqrt(3))
    assert rec.settings["seeds"] == [0, 1, 2] and rec.settings["window"] == [3000.0, 7920.0]
    dissolving = seeds(largest_cluster_fraction=0.2, internal_motion=0.3,
                       cluster_lifetime=40.0, cluster_lifetime_lower_bound=40.0)
    assert a_frozen_exact_record(dissolving).verdict == "fails"
    with pytest.raises(ValueError, match="is empty"):
        a_frozen_exact_record([])


def test_a_frozen_paper_scan_records():
    # the simulation's own record of every step end (RunFile.overlap_diagnostics)
    ov = lambda m, counts: {"max": m, "median": m / 2, "n": sum(counts),
                            "edges": [1e-3, 1e-2, 1e-1], "counts": counts}
    by_dt = {0.5: seeds(overlap_steps=ov(0.3, [1, 3])),
             0.05: seeds(largest_cluster_fraction=0.2, cluster_lifetime=30.0,
                         overlap_steps=ov(0.01, [2, 0]))}
    recs = a_frozen_paper_records(by_dt)
    assert [r.id for r in recs] == ["a_frozen_paper_dt0.05", "a_frozen_paper_dt0.5"]
    assert [r.dt for r in recs] == [0.05, 0.5]
    assert [r.verdict for r in recs] == ["fails", "holds"]
    d = recs[1].to_dict()
    assert d["dt"] == 0.5 and d["overlap_max"] == 0.3
    assert d["overlap_histogram"]["counts"] == [3, 9]  # summed over the 3 seeds
    assert d["overlap_pair_steps"] == 12
    assert d["seeds_frozen"] == 3 and recs[0].extra["seeds_frozen"] == 0
    # the median pair-step lies in the bin [1e-2, 1e-1): its geometric centre
    assert d["overlap_median"] == pytest.approx(math.sqrt(1e-3))
    assert recs[0].extra["overlap_median"] == pytest.approx(math.sqrt(1e-5))
    with pytest.raises(ValueError, match="analyses_by_dt is empty"):
        a_frozen_paper_records({})
    # the scan's summary: holds as soon as one dt gives the frozen cluster
    top = a_frozen_paper_record(recs)
    assert top.id == "a_frozen_paper" and top.verdict == "holds" and top.dt is None
    d = top.to_dict()
    assert d["dt_frozen"] == [0.5] and d["verdicts"] == {"0.05": "fails", "0.5": "holds"}
    assert d["ours"]["largest_cluster_fraction"] == {"0.05": pytest.approx(0.2),
                                                     "0.5": pytest.approx(0.9)}
    assert d["ours"]["overlap_max"] == {"0.05": 0.01, "0.5": 0.3}
    assert d["settings"]["dt"] == [0.05, 0.5] and len(d["settings"]["files"]) == 6
    assert "dt 0.5: holds, 3 of 3 seeds frozen" in top.notes
    assert a_frozen_paper_record(recs[:1]).verdict == "fails"
    with pytest.raises(ValueError, match="dt_records is empty"):
        a_frozen_paper_record([])


def test_bc_broad_rules():
    a = seeds(density_correlation_length=3.0, uniformity_index=2.0, spread=0.01)
    broad = seeds(density_correlation_length=8.0, spread=0.01)
    assert bc_broad_record(a, broad, broad, BASE30).verdict == "holds"
    assert bc_broad_record(a, broad, a, BASE30).verdict == "partly"
    assert bc_broad_record(a, a, a, BASE30).verdict == "fails"
    # (a) still uniform: broader than nothing is only partly the claim
    a_uniform = seeds(density_correlation_length=3.0, uniformity_index=0.55, spread=0.01)
    assert bc_broad_record(a_uniform, broad, broad, BASE30).verdict == "partly"


def test_d_unsteady_rules():
    b = seeds(pattern_persistence=math.inf)  # capped at half the window, 2460
    d_unsteady = seeds(n=15, st=10.0, pattern_persistence=200.0, uniformity_index=2.0,
                       spread=0.05)
    assert d_unsteady_record(d_unsteady, b, BASE15).verdict == "holds"
    steady = seeds(n=15, st=10.0, pattern_persistence=math.inf, uniformity_index=2.0)
    assert d_unsteady_record(steady, b, BASE15).verdict == "partly"
    flat = seeds(n=15, st=10.0, pattern_persistence=math.inf,
                 uniformity_index=0.8, V_c=float("nan"))
    rec = d_unsteady_record(flat, b, BASE15)
    assert rec.verdict == "fails" and rec.ours["persistence_d"] == pytest.approx(2460.0)


def test_n60_frozen_rules():
    def by_n(motions, frac60=0.9):
        return {n: seeds(st=10.0, n=n, internal_motion=m, spread=0.02,
                         largest_cluster_fraction=frac60 if n == 60 else 0.5)
                for n, m in zip((15, 30, 45, 60), motions)}

    assert n60_frozen_record(by_n([0.6, 0.4, 0.2, 0.05])).verdict == "holds"
    assert n60_frozen_record(by_n([0.6, 0.4, 0.3, 0.25])).verdict == "partly"
    assert n60_frozen_record(by_n([0.3, 0.3, 0.3, 0.3])).verdict == "fails"
    # frozen "like St' = 0": within two errors of the St' = 0 reference
    rec = n60_frozen_record(by_n([0.6, 0.4, 0.3, 0.2]), st0=seeds(n=60, internal_motion=0.2))
    assert rec.verdict == "holds" and rec.extra["st0_internal_motion"] == pytest.approx(0.2)
    assert set(rec.ours) >= {"internal_motion_n15", "internal_motion_n60"}
    with pytest.raises(ValueError, match="at least two N"):
        n60_frozen_record({60: seeds()})


def test_wall_larger_st_matching_st_is_interpolated_in_log_st():
    hv = {10.0: 0.01, 100.0: 0.03, 1000.0: 0.05}
    scan = {s: seeds(st=s, horizontal_velocity_variance=v, collision_rate=v)
            for s, v in hv.items()}
    wall = seeds(st=10.0, wall=True, horizontal_velocity_variance=0.02, collision_rate=0.04)
    rec = wall_larger_st_record(wall, scan)
    # 0.02 lies halfway between 10 and 100 in log St': sqrt(1000); 0.04 between 100, 1000
    assert rec.extra["matching_st"]["horizontal_velocity_variance"] == \
        pytest.approx(10 ** 1.5)
    assert rec.extra["matching_st"]["collision_rate"] == pytest.approx(10 ** 2.5)
    assert rec.verdict == "partly"  # matching St' 31.6 and 316 differ by more than 3x
    wall2 = seeds(st=10.0, wall=True, horizontal_velocity_variance=0.03, collision_rate=0.035)
    assert wall_larger_st_record(wall2, scan).verdict == "holds"
    wall3 = seeds(st=10.0, wall=True, horizontal_velocity_variance=0.005, collision_rate=0.01)
    rec3 = wall_larger_st_record(wall3, scan)
    assert rec3.verdict == "fails"
    assert rec3.extra["matching_st"]["collision_rate"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="must include the wall run"):
        wall_larger_st_record(wall, {100.0: scan[100.0]})


def test_uniform_unstable_scores_every_run():
    base = {30: BASE30, 15: BASE15}
    runs = {k: seeds(n=15 if k == "d" else 30, uniformity_index=2.0, spread=0.01)
            for k in "abcd"}
    runs["e"] = seeds(uniformity_index=0.52, spread=0.01)
    assert uniform_unstable_record(runs, base).verdict == "holds"
    runs["a"] = seeds(uniformity_index=0.95 * 0.5 * LEAVES_UNIFORM, spread=0.01)  # stays
    rec = uniform_unstable_record(runs, base)
    assert rec.verdict == "partly" and "(a) stays (paper: leaves)" in rec.notes
    runs["b"] = runs["c"] = runs["a"]
    assert uniform_unstable_record(runs, base).verdict == "fails"
    with pytest.raises(ValueError, match="lacks the runs e"):
        uniform_unstable_record({k: runs[k] for k in "abcd"}, base)


# ---------------------------------------------------------------------------
# kinematic waves

def test_kinematic_wave_speed_is_the_derivative_of_the_flux():
    phi = np.linspace(0.01, 0.3, 7)
    h = 1e-6
    flux = lambda p: p * 0.5 * (1 - p) ** 3.2
    np.testing.assert_allclose(kinematic_wave_speed(phi, 0.5, 3.2),
                               (flux(phi + h) - flux(phi - h)) / (2 * h), rtol=1e-7)


def test_volume_fraction_of_the_paper_cell():
    # 30 spheres of volume 4 pi/3 in 6 x 2 x 80 = 960
    assert volume_fraction(30, (6, 2, 80)) == pytest.approx(30 * 4 * math.pi / 3 / 960)


def synthetic_curve(u1=0.5, n=3.0, k=4):
    ns = list(range(5, 61, 5))
    phi = np.array([volume_fraction(m, (6, 2, 80)) for m in ns])
    u = np.tile(u1 * (1 - phi) ** n, (k, 1)) * (1 + 0.01 * np.arange(k)[:, None])
    return {"ns": ns, "phi": phi.tolist(), "U": u, "U1": u1, "box": [6.0, 2.0, 80.0],
            "hydro": "sd", "seeds": k}


def test_fit_recovers_a_richardson_zaki_law():
    fit = fit_settling_curve(synthetic_curve(0.5, 3.0))
    np.testing.assert_allclose(fit["n"], 3.0, rtol=1e-9)
    np.testing.assert_allclose(fit["u1"], 0.5 * (1 + 0.01 * np.arange(4)), rtol=1e-9)
    # dilute line of (1 - phi)^3 over phi <= 0.087: slope between -3 and -2.5
    assert np.all((fit["dilute_slope"] < -2.5) & (fit["dilute_slope"] > -3.0))


def test_kinematic_wave_record_compares_c_with_v_c():
    curve = synthetic_curve(0.5, 3.0)
    phi30 = volume_fraction(30, (6, 2, 80))
    c30 = float(np.mean(kinematic_wave_speed(phi30, 0.5 * (1 + 0.01 * np.arange(4)), 3.0)))
    runs = {"b": seeds(st=10.0, V_c=0.5 * c30), "c": seeds(st=100.0, V_c=c30)}
    rec = kinematic_wave_record(curve, runs)
    d = rec.to_dict()
    assert d["c_n30"] == pytest.approx(c30, rel=1e-9)
    assert d["c_n15"] > d["c_n30"] > 0
    assert d["fit"]["n"] == pytest.approx(3.0) and d["fit"]["batchelor_slope"] == BATCHELOR_SLOPE
    assert d["per_run"]["c"]["agrees"] and not d["per_run"]["b"]["agrees"]
    assert rec.verdict == "holds"
    assert kinematic_wave_record(curve, {"b": runs["b"]}).verdict == "partly"
    flat = synthetic_curve(0.5, 0.0)
    assert kinematic_wave_record(flat, runs).verdict == "fails"


def test_settling_curve_free_draining_is_flat():
    curve = settling_curve(ns=(5, 10, 30), seeds=2, hydro="none")
    np.testing.assert_allclose(curve["U"], 1.0)
    assert curve["U1"] == 1.0
    fit = fit_settling_curve(curve, dilute_n=10)
    np.testing.assert_allclose(fit["n"], 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="at least 3"):
        settling_curve(ns=(5, 10), seeds=2, hydro="none")
    with pytest.raises(ValueError, match="seeds must be"):
        settling_curve(ns=(5, 10, 15), seeds=1, hydro="none")


# ---------------------------------------------------------------------------
# output

def test_write_claims_markdown_and_html(tmp_path):
    recs = [a_frozen_exact_record(seeds()),
            kinematic_wave_record(synthetic_curve(), {"c": seeds(st=100.0)})]
    paths = write_claims(recs, tmp_path, commands=["granviz reproduce --out DIR --claims"])
    data = json.loads((tmp_path / "claims.json").read_text())
    assert [r["id"] for r in data] == ["a_frozen_exact", "kinematic_wave"]
    assert all(r["verdict"] in VERDICTS for r in data)
    md = (tmp_path / "claims.md").read_text()
    assert "`a_frozen_exact` | **holds**" in md and "granviz reproduce --out DIR" in md
    assert paths["md"].endswith("claims.md")
    assert "| `kinematic_wave` |" in claims_markdown(recs)
    html = claims_html(recs, {"x": b"\x89PNG\r\n\x1a\n0000"})
    assert html.startswith("<section id='claims'>") and html.endswith("</section>")
    assert "data:image/png;base64," in html and "one sharp cluster" in html


def test_reproduce_claims_command_on_tiny_runs(tmp_path):
    from granviz import cli

    out = tmp_path / "claims"
    argv = ["reproduce", "--claims", "--out", str(out), "--seeds", "3", "--t-end", "150",
            "--hydro", "rpy", "--no-progress"]
    assert cli.main(argv) == 0
    data = json.loads((out / "claims.json").read_text())
    ids = [r["id"] for r in data]
    paper_ids = [f"a_frozen_paper_dt{dt:g}" for dt in (0.05, 0.1, 0.3, 0.5, 1.0)]
    assert ids == ["a_frozen_exact", "a_frozen_paper", *paper_ids, "bc_broad", "n60_frozen",
                   "d_unsteady", "wall_larger_st", "uniform_unstable", "restitution_b",
                   "restitution_c", "kinematic_wave"]
    for r in data:
        assert set(r) >= {"id", "claim", "metric", "paper", "ours", "error", "seeds",
                          "verdict", "notes", "settings"}
        assert r["verdict"] in VERDICTS and r["seeds"] >= 3
    kw = data[-1]
    assert kw["c_n30"] > 0 and kw["c_n15"] > kw["c_n30"]
    assert kw["settings"]["hydro"] == "sd"  # the settling curve is always sd
    assert data[0]["settings"]["hydro"] == "rpy" and data[0]["settings"]["seeds"] == [0, 1, 2]
    text = (out / "report.html").read_text(encoding="utf-8")
    assert text.count("<section id='claims'>") == 1
    srcs = re.findall(r"src='(data:image/png;base64,[^']*)'", text)
    assert len(srcs) == 4  # Figs. 1, 2 and the two claims figures
    assert base64.b64decode(srcs[-1].split(",", 1)[1]).startswith(b"\x89PNG")
    h5 = sorted(p for p in os.listdir(out) if p.endswith(".h5"))
    # (a)-(e), St' 30, 300, 1000, the wall, (a) with the paper's stepping at 5 dt,
    # St' = 10 at N = 45 and 60, St' = 0 at N = 60, and (b), (c) wet: 3 seeds each
    assert len(h5) == 57
    paper = data[ids.index("a_frozen_paper_dt1")]
    assert paper["settings"]["contact"] == "paper" and paper["settings"]["dt"] == 1.0
    assert paper["overlap_max"] > 0.0  # far field only: Euler steps overlap freely
    mtimes = {p: os.path.getmtime(out / p) for p in h5}
    # again: every run is skipped (files untouched), the section is replaced, not added
    assert cli.main(argv) == 0
    assert {p: os.path.getmtime(out / p) for p in h5} == mtimes
    assert (out / "report.html").read_text(encoding="utf-8").count("<section id='claims'>") == 1


def test_reproduce_claims_needs_three_seeds(tmp_path, capsys):
    from granviz import cli

    assert cli.main(["reproduce", "--claims", "--out", str(tmp_path), "--seeds", "2"]) == 2
    assert "--claims needs --seeds >= 3" in capsys.readouterr().err


def test_plan_claim_runs_shares_the_reproduce_files_and_selects_by_claim(tmp_path):
    from granviz.paper.claims import plan_claim_runs
    from granviz.paper.table1 import plan_runs

    specs = plan_claim_runs(tmp_path, seeds=3)
    assert sorted(specs) == ["a", "a_paper_dt0.05", "a_paper_dt0.1", "a_paper_dt0.3",
                             "a_paper_dt0.5", "a_paper_dt1", "b", "b_wet", "c", "c_wet", "d",
                             "e", "n45_st10", "n60_st0", "n60_st10", "st1000", "st30", "st300",
                             "wall_st10"]
    assert [(s.params.st, s.params.n, s.params.restitution) for s in specs["c_wet"]] == [
        (100.0, 30, "wet")] * 3  # Table I (c), wet
    ov = specs["n60_st10"][0].params.rest_overlap  # deferred rests: in the name
    assert os.path.basename(specs["n60_st10"][0].path) == (
        f"n60_st10_sd_dt0.1_rest0.01_ov{ov:g}_seed0.h5")
    scan = specs["a_paper_dt0.5"]
    assert [s.params for s in scan] == [SimParams.preset("a", seed=k, dt=0.5, contact="paper")
                                        for k in range(3)]
    assert os.path.basename(scan[1].path) == "a_paper_sd_dt0.5_seed1.h5"
    # the scan keeps its own time steps when the others are given one
    assert plan_claim_runs(tmp_path, dt=0.05, claims=["a_frozen_paper"])[
        "a_paper_dt1"][0].params.dt == 1.0
    assert [s.path for s in specs["b"]] == [s.path for s in plan_runs(tmp_path, "b", seeds=3)]
    assert all(s.params.wall and s.params.st == 10.0 for s in specs["wall_st10"])
    assert sorted(plan_claim_runs(tmp_path, claims=["d_unsteady"])) == ["b", "d"]
    assert sorted(plan_claim_runs(tmp_path, claims=["n60_frozen"])) == [
        "b", "d", "n45_st10", "n60_st0", "n60_st10"]
    with pytest.raises(ValueError, match="claims must be among"):
        plan_claim_runs(tmp_path, claims=["n61_frozen"])


def test_reproduce_claims_refuses_an_unknown_claim(tmp_path, capsys):
    from granviz import cli

    assert cli.main(["reproduce", "--out", str(tmp_path), "--claims", "n61_frozen"]) == 2
    assert "--claims must name claims among" in capsys.readouterr().err
    assert not os.listdir(tmp_path)  # refused before any run


def test_kinematic_wave_record_takes_the_sweep_cells():
    curve = synthetic_curve(0.5, 3.0)
    phi15 = volume_fraction(15, (6, 2, 80))
    c15 = float(np.mean(kinematic_wave_speed(phi15, 0.5 * (1 + 0.01 * np.arange(4)), 3.0)))
    # as in a summary.json: inf as "inf", NaN as None
    sweep = {"cells": [
        {"st": 0.0, "n": 15, "n_seeds": 3, "V_c": {"mean": c15, "err": 0.001}},
        {"st": "inf", "n": 30, "n_seeds": 3, "V_c": {"mean": None, "err": None}},
        {"st": 1000.0, "n": 30, "n_seeds": 3, "V_c": {"mean": 0.01, "err": 0.001}}]}
    rec = kinematic_wave_record(curve, {"b": seeds(st=10.0, V_c=0.01)}, sweep=sweep)
    per = rec.extra["per_run"]
    assert set(per) == {"b", "sweep_st0_n15", "sweep_st1000_n30"}  # no pattern: left out
    assert per["sweep_st0_n15"]["agrees"] and not per["sweep_st1000_n30"]["agrees"]
    assert per["sweep_st0_n15"]["seeds"] == 3 and rec.verdict == "holds"


def test_insert_section_replaces_and_refuses(tmp_path):
    from granviz.paper.report import insert_section

    path = tmp_path / "report.html"
    path.write_text("<html><body><h2>Commands</h2><pre>x</pre></body></html>")
    insert_section(path, "<section id='claims'>one</section>")
    insert_section(path, "<section id='claims'>two</section>")
    text = path.read_text()
    assert text.count("<section id='claims'>") == 1 and "two" in text and "one" not in text
    assert text.index("<section id='claims'>") < text.index("<h2>Commands</h2>")
    with pytest.raises(ValueError, match="must start with"):
        insert_section(path, "<div>x</div>")
