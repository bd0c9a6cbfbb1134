"""``auto`` fidelity: cheapest measured settings for an accuracy on V-bar.

The numbers come from the packaged table ``granviz/fidelity_table.json``, a
copy of ``assets/bench/fidelity.json`` written by ``granviz bench --out
assets/bench`` (chart 1, paper run (b)); regenerate both together.
"""

import json
import math
import pathlib

import pytest

from granviz import fidelity
from granviz.fidelity import choose_settings, load_table
from sim import SimParams

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def table():
    return load_table()


def test_packaged_table_is_the_committed_bench_table():
    packaged = json.loads((ROOT / "granviz" / "fidelity_table.json").read_text())
    committed = json.loads((ROOT / "assets" / "bench" / "fidelity.json").read_text())
    assert packaged == committed


def test_default_is_the_cheapest_measured_setting_within_one_percent(table):
    c = choose_settings()
    assert c.accuracy == 0.01 and c.predicted_error <= 0.01
    ok = [r for r in table["rows"] if r["vbar_err_bound"] <= 0.01]
    assert c.predicted_cost_us == min(r["cost_us"] for r in ok)
    assert set(c.overrides) == set(fidelity.KNOBS)
    # the choice is a valid simulation, on the runner's 0.3 sampling grid
    p = SimParams.preset("b", **c.overrides)
    assert abs(0.3 / p.dt - round(0.3 / p.dt)) < 1e-9
    assert c.speedup_vs_reference > 1.0
    assert c.label in c.explanation and "%" in c.explanation


def test_the_sd_default_settings_miss_one_percent_against_the_reference(table):
    # measured: SD with r_lub = 4 settles ~4 % faster than with r_lub = 10
    by = {r["label"]: r for r in table["rows"]}
    d = by["sd (default)"]
    assert d["vbar_err"] - 2 * d["vbar_err_se"] > 0.01
    # and the 1 % choice is not dearer than it
    assert choose_settings(0.01).predicted_cost_us <= d["cost_us"]


def test_looser_accuracy_is_never_dearer_and_far_field_levels_appear(table):
    costs = [choose_settings(a).predicted_cost_us for a in (0.005, 0.01, 0.03, 0.3, 5.0)]
    assert costs == sorted(costs, reverse=True)
    # free draining is off by a factor ~3.7 in V-bar (1 against ~0.27), so
    # only an accuracy looser than that picks it
    none = min((r for r in table["rows"] if r["overrides"]["hydro"] == "none"),
               key=lambda r: r["cost_us"])
    assert none["vbar_err"] > 2.0
    assert choose_settings(none["vbar_err_bound"] * 1.01).overrides["hydro"] == "none"
    assert choose_settings(0.05).overrides["hydro"] == "sd"


def test_unreachable_and_malformed_accuracies_are_clear_errors(table):
    best = min(r["vbar_err_bound"] for r in table["rows"])
    with pytest.raises(ValueError, match="beyond every measured setting"):
        choose_settings(best / 10.0)
    for bad in (0.0, -0.01, math.nan, math.inf, "abc", None):
        with pytest.raises(ValueError, match="accuracy"):
            choose_settings(bad)


def test_scene_keeps_its_own_fields_and_says_when_it_differs_from_run_b():
    c = choose_settings(0.01, scene="d")                 # N = 15
    assert c.params.n == 15 and c.params.st == 10.0
    for k, v in c.overrides.items():
        assert getattr(c.params, k) == v
    assert "differs in N" in c.explanation
    # cost scaled with the measured exponent (~N^1.5 - N^2 for sd)
    base = choose_settings(0.01)
    assert c.predicted_cost_us < base.predicted_cost_us
    same = choose_settings(0.01, scene=SimParams.preset("b"))
    assert "differs" not in same.explanation
    assert same.predicted_cost_us == base.predicted_cost_us
    with pytest.raises(ValueError, match="scene"):
        choose_settings(0.01, scene=42)


def test_choice_round_trips_through_json():
    d = choose_settings(0.02, scene="b").to_dict()
    back = json.loads(json.dumps(d))
    assert back["overrides"] == d["overrides"]
    assert SimParams.from_dict({**back["params"], "box": back["params"]["box"]}).n == 30


def test_bad_tables_are_refused(tmp_path):
    with pytest.raises(ValueError, match="schema"):
        load_table({"rows": []})
    with pytest.raises(ValueError, match="no measured rows"):
        load_table({"schema": "granviz.fidelity/1", "rows": []})
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"schema": "granviz.fidelity/1", "rows": [
        {"label": "x", "group": "hydro", "cost_us": 1.0, "vbar_err": 0.5, "vbar_err_se": 0.0,
         "vbar_err_bound": 0.5,
         "overrides": {k: getattr(SimParams(), k) for k in fidelity.KNOBS}}]}))
    assert choose_settings(0.6, table=str(p)).label == "x"
    with pytest.raises(ValueError, match="best is 0.5"):
        choose_settings(0.4, table=str(p))
