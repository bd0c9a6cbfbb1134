"""granviz analyze (granviz.cli.analyze)."""

import json

import pytest

from granviz import cli
from granviz.runs.runner import run_to_file
from sim import SimParams


def _granviz(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_analyze_json_of_a_rigidly_falling_short_run(tmp_path, capsys):
    out = tmp_path / "a.h5"
    assert _granviz(capsys, "run", "--preset", "a", "--hydro", "none", "--t-end", 60,
                    "--out", out, "--no-progress")[0] == 0
    code, stdout, err = _granviz(capsys, "analyze", out, "--json")
    assert code == 0, err
    r = json.loads(stdout)
    assert {"V_c", "V_bar", "f_c_over_f0", "f_s_over_f0", "alpha", "alpha_err", "f0",
            "n_last", "n_samples", "note", "params", "fit_range_over_f0"} <= r.keys()
    # 201 samples: the largest power of two is 128, and the output says so
    assert r["n_samples"] == 201 and r["n_last"] == 128 and "128" in r["note"]
    # St' = 0 without hydrodynamics: every sphere falls at exactly U0, the pattern too
    assert r["V_bar"] == 1.0
    assert r["V_c"] == pytest.approx(1.0, rel=0.01)
    assert r["f0"] == pytest.approx(1 / (128 * 0.3))
    assert r["f_s_over_f0"] == pytest.approx(128 * 0.3 / 4)  # f_s = V-bar / 4
    assert r["f_c_over_f0"] == pytest.approx(r["V_c"] * 128 * 0.3 / 80)
    assert r["params"]["st"] == 0.0 and r["params"]["hydro"] == "none"
    code, text, _ = _granviz(capsys, "analyze", out)
    assert code == 0 and "V_c" in text and "alpha" in text and "note:" in text


def test_analyze_refuses_a_run_too_short_to_analyse(tmp_path, capsys):
    out = tmp_path / "s.h5"
    run_to_file(SimParams(n=5, hydro="none"), 3.0, out, progress=False)
    code, _, err = _granviz(capsys, "analyze", out)
    assert code == 2 and "only 11 samples" in err and err.count("\n") == 1


def test_run_contact_paper_and_analyze_report_the_overlaps(tmp_path, capsys):
    out = tmp_path / "p.h5"
    code, text, err = _granviz(capsys, "run", "--preset", "b", "--hydro", "rpy", "--dt", "0.3",
                               "--contact", "paper", "--t-end", 60, "--out", out,
                               "--no-progress")
    assert code == 0, err
    assert "contact = paper" in text and "overlaps: deepest" in text
    code, stdout, err = _granviz(capsys, "analyze", out, "--json")
    assert code == 0, err
    r = json.loads(stdout)
    assert r["params"]["contact"] == "paper" and r["params"]["gap_min"] == 1e-10
    o = r["overlap"]
    assert o["max"] > 0.0 and o["n"] == sum(o["counts"]) > 0
    assert 0.0 < o["median"] <= o["max"]
    code, text, _ = _granviz(capsys, "analyze", out)
    assert code == 0 and "contact = paper" in text
    assert f"deepest {o['max']:.3g} a, median {o['median']:.3g} a over {o['n']}" in text
    # the default is the exact model
    exact = tmp_path / "e.h5"
    assert _granviz(capsys, "run", "--preset", "b", "--hydro", "rpy", "--dt", "0.3",
                    "--t-end", 60, "--out", exact, "--no-progress")[0] == 0
    code, text, _ = _granviz(capsys, "analyze", exact)
    assert "contact = exact" in text and "found by the end-of-step check" in text
