"""``granviz bench --out DIR``: the four speed-accuracy charts (issue 5).

One quick run (``run_charts(quick=True)``) is shared by the tests of this
file; they check that every file is written, that the JSON holds finite
numbers with the Pareto front flagged and consistent, and the behaviour the
charts exist to show (Euler diverging past dt = 2 St', the exact update
bounded, the lubrication cut-off moving V-bar). No timing is asserted.
"""

import json
import math

import numpy as np
import pytest

from granviz import fidelity
from granviz.bench import charts as bench_charts

CHARTS = ("accuracy_cost", "time_step", "scaling", "peers")


@pytest.fixture(scope="module")
def bench_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    assert bench_charts.run_charts(str(out), quick=True, repeats=2, log=lambda m: None) == 0
    return out


def _load(bench_dir, name):
    with open(bench_dir / f"{name}.json", encoding="utf-8") as fh:
        return json.load(fh)


def test_every_chart_is_written_as_png_and_json(bench_dir):
    for name in CHARTS:
        png = (bench_dir / f"{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000
        _load(bench_dir, name)
    summary = _load(bench_dir, "summary")
    assert summary["quick"] is True
    assert {f"{c}.png" for c in CHARTS} <= set(summary["files"])
    assert "fidelity.json" in summary["files"]


def test_accuracy_cost_rows_are_finite_and_the_pareto_front_is_consistent(bench_dir):
    rows = _load(bench_dir, "accuracy_cost")["rows"]
    assert len(rows) >= 8
    for r in rows:
        for k in ("cost_us", "cost_us_measured", "setup_s", "vt_err", "vbar_err",
                  "vbar_err_se", "vbar_err_bound"):
            assert isinstance(r[k], float) and math.isfinite(r[k]), (r["label"], k)
        assert r["cost_us"] > 0 and r["vbar_err_bound"] >= abs(r["vbar_err"])
        assert isinstance(r["pareto"], bool) and isinstance(r["pareto_vt"], bool)
        assert set(r["overrides"]) == set(fidelity.KNOBS)
    cost = np.array([r["cost_us"] for r in rows])
    err = np.array([r["vbar_err_bound"] for r in rows])
    front = np.array([r["pareto"] for r in rows])
    assert front.any()
    assert np.array_equal(front, bench_charts.pareto_front(cost, err))
    # the cheapest setting and the most accurate one are always on the front
    assert front[np.argmin(cost)] and front[np.argmin(err)]
    # no front point is beaten in both cost and error by any other row
    for i in np.flatnonzero(front):
        assert not np.any((cost < cost[i]) & (err < err[i]))


def test_accuracy_cost_shows_the_known_model_errors(bench_dir):
    res = _load(bench_dir, "accuracy_cost")
    by = {r["label"]: r for r in res["rows"]}
    # free draining: V-bar = 1 against ~0.3 with hydrodynamics (paper: 0.28)
    assert by["none"]["vbar_err"] > 1.0
    # far field only settles faster than SD
    assert by["rpy"]["vbar_err"] > 3 * by["rpy"]["vbar_err_se"] > 0
    # the lubrication cut-off: r_lub = 6 is closer to the r_lub = 10 reference
    # than the default 4 (both errors positive: fewer corrections, faster)
    d4, d6 = by["sd (default)"], by["sd r_lub=6"]
    assert d4["vbar_err"] - 2 * d4["vbar_err_se"] > d6["vbar_err"] + 2 * d6["vbar_err_se"] > 0
    # the runnable reference (table) against the direct Ewald sum
    assert res["reference"]["vt_err_vs_direct"] < 1e-5


def test_fidelity_table_of_the_run_is_readable_by_choose_settings(bench_dir):
    path = bench_dir / "fidelity.json"
    table = fidelity.load_table(str(path))
    choice = fidelity.choose_settings(0.05, table=str(path))
    assert choice.predicted_error <= 0.05
    ok = [r for r in table["rows"] if r["vbar_err_bound"] <= 0.05]
    assert choice.predicted_cost_us == min(r["cost_us"] for r in ok)


def test_time_step_chart_shows_euler_diverging_and_the_exact_update_bounded(bench_dir):
    ts = _load(bench_dir, "time_step")
    assert ts["limits"]["euler"] == 2.0
    for case in ("constant", "varying"):
        for st in ts["st"]:
            d = ts["cases"][case][str(st)]
            ratio = np.array(d["dt"]) / st
            euler = d["euler"]
            for r, e, div in zip(ratio, euler["error"], euler["diverged"]):
                if e is None:
                    continue
                if r > 4.0:
                    assert div, (case, st, r)
                if r < 1.5 and case == "constant":
                    # |1 - dt/St'| < 1: the error decays, stays below v_t
                    assert e < 1.0
            exact = [e for e in d["exact"]["error"] if e is not None]
            assert not any(d["exact"]["diverged"])
            if case == "constant":
                assert max(exact) < 1e-12      # exact for a constant v_t
            else:
                assert max(exact) < 2 * 0.3 + 0.05  # bounded by the v_t swing


def test_scaling_and_peers_json_hold_finite_costs(bench_dir):
    sc = _load(bench_dir, "scaling")
    for hydro in ("none", "rpy", "sd"):
        for d in sc["hydro"][hydro]:
            assert d["total_us"] > 0
            parts = sum(d[k + "_us"] for k in ("mobility", "lubrication", "solve", "collisions"))
            assert parts <= 1.05 * d["total_us"]
        assert math.isfinite(sc["fits"][hydro]["total"]["exponent"])
    # GMRES reproduces the dense solve
    for d in sc["iterative"]:
        assert d["info"] == 0 and d["max_abs_diff"] < 1e-6
    peers = _load(bench_dir, "peers")
    for case in peers["cases"]:
        assert case["ours"]["max_abs_err"] <= case["tol"]
        assert case["numpy"]["max_abs_err"] <= case["tol"]
        ps = case["pystokes"]
        # pystokes is optional: either it ran at the same accuracy or it says why not
        assert ("skipped" in ps) or (ps["max_abs_err"] <= case["tol"] and ps["ratio"] > 0)
