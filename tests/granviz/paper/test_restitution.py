"""Claims records of the elastic and wet contact rules (granviz.paper.restitution)."""

import math

import pytest

from granviz.paper.restitution import compare, plan, records


def test_records_compare_the_rules_over_seeds():
    an = {("b", "elastic"): [{"V_c": 0.10, "alpha": -1.4}, {"V_c": 0.12, "alpha": -1.5},
                             {"V_c": 0.11, "alpha": -1.45}],
          ("b", "wet"): [{"V_c": 0.20, "alpha": -1.41}, {"V_c": 0.22, "alpha": -1.52},
                         {"V_c": 0.21, "alpha": -1.44}]}
    (r,) = records(an, runs=("b",))
    assert r["id"] == "restitution_b" and r["seeds"] == 3
    assert set(r) == {"id", "claim", "metric", "paper", "ours", "error", "seeds", "verdict",
                      "notes", "settings"}
    assert r["ours"]["V_c_elastic"] == pytest.approx(0.11)
    assert r["error"]["V_c_elastic"] == pytest.approx(0.01 / math.sqrt(3))
    assert r["ours"]["V_c_wet_minus_elastic"] == pytest.approx(0.10)
    # V_c moves (0.10 against errors of 0.006), alpha does not: one of two
    assert r["verdict"] == "partly"
    assert "moves V_c beyond" in r["notes"] and "alpha" not in r["notes"].split(";")[0]
    assert r["paper"]["V_c"] == 0.12  # Ichiki (1995) Table II, run (b)


def test_plan_refuses_bad_seeds():
    with pytest.raises(ValueError, match="seeds"):
        plan("x", seeds=0)


def test_compare_on_a_short_run(tmp_path):
    # 2 seeds of 1250 a/U0 with the free-draining level: the machinery end
    # to end, not the physics (the spectrum needs >= 4096 samples)
    recs = compare(tmp_path, runs=("b",), seeds=2, t_end=1250.0, hydro="none", workers=1,
                   progress=False)
    (r,) = recs
    assert r["seeds"] == 2
    for key in ("V_c_elastic", "V_c_wet", "alpha_elastic", "alpha_wet"):
        assert math.isfinite(r["ours"][key]), key
    assert len(list(tmp_path.glob("*.h5"))) == 4
    # the record names its files, not the directory they were run in
    files = r["settings"]["elastic"]["files"] + r["settings"]["wet"]["files"]
    assert sorted(files) == sorted(f.name for f in tmp_path.glob("*.h5"))
