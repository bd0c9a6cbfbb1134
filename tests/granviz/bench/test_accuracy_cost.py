"""granviz/bench/accuracy_cost.py: chart 1, accuracy against cost, and the fidelity table."""

import math

import numpy as np
import pytest

from granviz import fidelity
from granviz.bench import accuracy_cost
from granviz.bench.accuracy_cost import REFERENCE, candidate_settings, pareto_front


def test_pareto_front_of_a_hand_made_set():
    cost = [1.0, 2.0, 3.0, 2.0, 5.0, np.nan, 4.0]
    err = [0.5, 0.2, 0.2, 0.3, 0.01, 0.0, 0.2 * (1 + 1e-12)]
    # 0: cheapest; 1: beats 2, 3 and 6 (6's error equals 1's up to round-off);
    # 4: most accurate of the finite ones; 5: not finite, never on the front
    assert pareto_front(cost, err).tolist() == [True, True, False, False, True, False, False]
    assert pareto_front([], []).tolist() == []


def test_candidate_settings_are_distinct_and_start_at_the_reference():
    for quick in (True, False):
        cands = candidate_settings(quick)
        assert cands[0]["group"] == "reference" and cands[0]["label"] == "reference"
        assert cands[0]["knobs"] == {k: REFERENCE[k] for k in fidelity.KNOBS}
        keys = [tuple(c["knobs"][k] for k in fidelity.KNOBS) for c in cands]
        assert len(set(keys)) == len(keys)
        labels = [c["label"] for c in cands]
        assert len(set(labels)) == len(labels)
        assert {"none", "rpy", "sd (default)"} <= set(labels)
        for c in cands:
            # every dt lies on the 0.3 a/U0 sampling grid of the run loop
            assert abs(0.3 / c["params"].dt - round(0.3 / c["params"].dt)) < 1e-9, c["label"]
    assert len(candidate_settings(True)) < len(candidate_settings(False))


def test_accuracy_cost_rows_are_finite_and_the_pareto_front_is_consistent(load):
    rows = load("accuracy_cost")["rows"]
    assert len(rows) >= 8
    for r in rows:
        for k in ("cost_us", "cost_us_measured", "setup_s", "vt_err", "vbar_err",
                  "vbar_err_se", "vbar_err_bound"):
            assert isinstance(r[k], float) and math.isfinite(r[k]), (r["label"], k)
        assert r["cost_us"] > 0 and r["vbar_err_bound"] >= abs(r["vbar_err"])
        assert isinstance(r["pareto"], bool) and isinstance(r["pareto_vt"], bool)
        assert set(r["overrides"]) == set(fidelity.KNOBS)
        assert "params" not in r
    cost = np.array([r["cost_us"] for r in rows])
    err = np.array([r["vbar_err_bound"] for r in rows])
    front = np.array([r["pareto"] for r in rows])
    assert front.any()
    assert np.array_equal(front, pareto_front(cost, err))
    # the cheapest setting and the most accurate one are always on the front
    assert front[np.argmin(cost)] and front[np.argmin(err)]
    # no front point is beaten in both cost and error by any other row
    for i in np.flatnonzero(front):
        assert not np.any((cost < cost[i]) & (err < err[i]))


def test_accuracy_cost_shows_the_known_model_errors(load):
    res = load("accuracy_cost")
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
    assert res["alpha"] == {}  # long runs are not part of quick mode


def test_fidelity_table_of_the_run_is_readable_by_choose_settings(bench_dir, load):
    path = bench_dir / "fidelity.json"
    table = fidelity.load_table(str(path))
    assert table == load("fidelity")
    choice = fidelity.choose_settings(0.05, table=str(path))
    assert choice.predicted_error <= 0.05
    ok = [r for r in table["rows"] if r["vbar_err_bound"] <= 0.05]
    assert choice.predicted_cost_us == min(r["cost_us"] for r in ok)
    # the table's rows are the chart's rows, with the same numbers
    chart_rows = {r["label"]: r for r in load("accuracy_cost")["rows"]}
    for r in table["rows"]:
        assert r["cost_us"] == chart_rows[r["label"]]["cost_us"]
        assert r["vbar_err_bound"] == chart_rows[r["label"]]["vbar_err_bound"]
    assert set(table["cost_exponent_n"]) == {"none", "rpy", "sd"}


@pytest.mark.parametrize("knobs,same", [
    ({"tol": 1e-4}, True), ({"table_spacing": 0.4}, True), ({"r_lub": 6.0}, False),
    ({"dt": 0.3}, False)])
def test_settings_of_equal_work_share_a_cost_class(knobs, same):
    base = {"hydro": "sd", "tol": 1e-6, "table_spacing": 0.1, "r_lub": 4.0,
            "hydro_every": 1, "hydro_move": 0.0, "dt": 0.1}
    other = {**base, **knobs}
    assert (accuracy_cost._cost_class(base) == accuracy_cost._cost_class(other)) is same
    # below the sd level the lubrication cut-off changes nothing
    rpy = {**base, "hydro": "rpy"}
    assert accuracy_cost._cost_class(rpy) == accuracy_cost._cost_class({**rpy, "r_lub": 8.0})
