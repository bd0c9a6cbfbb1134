"""granviz reproduce: run management, Table II comparison, the offline report.

Tiny configurations only: hydro "rpy"/"none", t_end of 150 a/U0 or less, so
the spectral record is the largest power of two the run holds (256 samples,
the documented short-record mode) instead of the paper's 16384.
"""

import base64
import json
import math
import os
import re

import numpy as np
import pytest

from granviz import cli
from granviz.analysis.density import cluster_speed, smooth_kymograph
from granviz.analysis.spectra import analyze_series
from granviz.paper.report import table2_markdown, table2_rows
from granviz.paper.reproduce import display_command, reproduce
from granviz.paper.table1 import (DEFAULT_T_END, KYMO_T_MAX, N_LAST, PAPER_TABLE2, QUANTITIES,
                                  TRANSIENT_ALLOWANCE, default_t_end, plan_runs)
from granviz.paper.table2 import compare_with_paper, transient_time
from granviz.runs.campaign import ensure_run, run_all
from granviz.runs.runfile import RunFile
from granviz.runs.runner import run_to_file
from granviz.runs.sampling import DT_SAMPLE
from sim import SimParams

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _stat(mean, err):
    return {"mean": mean, "err": err}


def test_paper_table_and_default_length():
    # Table II of Ichiki (1995)
    assert PAPER_TABLE2["b"] == {"V_c": 0.12, "V_bar": 0.28, "f_c_over_f0": 8.0,
                                 "f_s_over_f0": 350.0, "alpha": -1.47}
    assert PAPER_TABLE2["c"]["alpha"] == -1.40 and PAPER_TABLE2["d"]["V_bar"] == 0.43
    # long enough for Fig. 1 (6000) and for the transient plus 16384 samples of 0.3
    assert DEFAULT_T_END >= KYMO_T_MAX
    assert DEFAULT_T_END >= TRANSIENT_ALLOWANCE + N_LAST * DT_SAMPLE
    assert default_t_end(transient=0.0) == 6000.0
    assert default_t_end(transient=2000.0) == 6930.0  # 6915.2 rounded up to 30


def test_plan_runs_uses_table1_settings(tmp_path):
    specs = plan_runs(tmp_path, runs="a,e", seeds=2, hydro="rpy")
    assert [(s.label, s.seed) for s in specs] == [("a", 0), ("a", 1), ("e", 0), ("e", 1)]
    a, e = specs[0].params, specs[2].params
    assert (a.st, a.n, a.box) == (0.0, 30, (6.0, 2.0, 80.0))  # Table I (a)
    assert math.isinf(e.st) and e.n == 30                     # Table I (e)
    assert os.path.basename(specs[1].path) == f"a_rpy_dt{a.dt:g}_seed1.h5"
    assert [s.label for s in plan_runs(tmp_path, runs="dcb", seeds=1)] == ["b", "c", "d"]
    with pytest.raises(ValueError, match="runs must be among"):
        plan_runs(tmp_path, runs="b,x")
    with pytest.raises(ValueError, match="seeds"):
        plan_runs(tmp_path, seeds=0)


def test_run_all_refuses_a_foreign_file_before_running(tmp_path):
    specs = plan_runs(tmp_path, runs="d,e", seeds=1, hydro="none")
    run_to_file(specs[1].params.replace(seed=9), 3.0, specs[1].path, progress=False)
    with pytest.raises(ValueError, match="other parameters"):
        run_all(specs, 3.0, workers=1, progress=False)
    assert not os.path.exists(specs[0].path)  # nothing ran


def test_compare_with_paper_difference_column():
    ours = {"b": {"V_c": {"mean": 0.15, "err": 0.01, "n": 4}, "V_bar": _stat(0.28, 0.02),
                  "f_c_over_f0": _stat(9.0, math.nan), "f_s_over_f0": _stat(300.0, 10.0),
                  "alpha": _stat(-1.40, 0.04)},
            "e": {q: _stat(1.0, 0.1) for q in QUANTITIES}}  # not in Table II
    comp = compare_with_paper(ours)
    assert list(comp) == ["b"]
    c = comp["b"]
    assert c["V_c"]["diff"] == pytest.approx(0.03)
    assert c["V_c"]["rel"] == pytest.approx(0.25)
    assert c["V_c"]["n_sigma"] == pytest.approx(3.0)
    # one run among 4 seeds scatters by err * sqrt(4) = 0.02
    assert c["V_c"]["seed_std"] == pytest.approx(0.02)
    assert c["V_c"]["z_single"] == pytest.approx(1.5)
    assert math.isnan(c["V_bar"]["z_single"])  # no seed count given
    assert c["V_bar"]["diff"] == pytest.approx(0.0, abs=1e-15)
    assert c["f_s_over_f0"]["diff"] == pytest.approx(-50.0)
    assert c["f_s_over_f0"]["n_sigma"] == pytest.approx(-5.0)
    assert math.isnan(c["f_c_over_f0"]["n_sigma"])  # neither side has an error
    # alpha: the paper's +-0.03 enters the combined error, sqrt(0.04^2 + 0.03^2) = 0.05
    assert c["alpha"]["diff"] == pytest.approx(0.07)
    assert c["alpha"]["n_sigma"] == pytest.approx(1.4)
    rows = {r["quantity"]: r for r in table2_rows({"comparison": comp})}
    assert rows["V_c (U0)"]["paper"] == "0.120"
    assert rows["V_c (U0)"]["ours"] == "0.150 ± 0.010"
    assert rows["V_c (U0)"]["difference"] == "+0.030"
    assert rows["alpha"]["paper"] == "-1.470 ± 0.030"
    assert rows["alpha"]["difference"] == "+0.070"
    assert rows["f_s / f0"]["relative"] == "-14 %"
    assert rows["V_c (U0)"]["z (one run)"] == "+1.5"


def test_transient_time_finds_steps():
    rng = np.random.default_rng(3)
    n = 4000
    t = np.arange(n) * DT_SAMPLE
    pattern = rng.normal(size=20)
    slab = np.where(t[:, None] >= 300.0, pattern[None, :], 0.0) + 5.0
    v_flat = np.full(n, 0.3)
    # a step in the slab variance at t = 300: the 150 a/U0 running mean is on the
    # steady value (band 0 after the step) once the window has passed it, i.e.
    # at a window centre of 300 + 75
    assert transient_time(slab, v_flat) == pytest.approx(375.0, abs=0.5)
    # a later step in V-bar (t = 450) sets the transient
    v_step = np.where(t >= 450.0, 0.3, 0.2)
    assert transient_time(slab, v_step) == pytest.approx(525.0, abs=0.5)
    # nothing changes: no transient
    assert transient_time(np.full((n, 20), 1.5), v_flat) == 0.0
    with pytest.raises(ValueError, match="needs at least"):
        transient_time(slab[:900], v_flat[:900])


def test_smooth_kymograph_is_the_v_c_smoothing_of_analyze_series():
    rng = np.random.default_rng(11)
    kymo = rng.random((400, 80))
    sm = smooth_kymograph(kymo, 1.0, 4.0)
    # a periodic moving sum over 4 bins: bin j holds bins j-1 .. j+2
    np.testing.assert_allclose(sm[:, 10], kymo[:, 9:13].sum(axis=1))
    np.testing.assert_allclose(sm[:, 0], kymo[:, [79, 0, 1, 2]].sum(axis=1))
    np.testing.assert_allclose(sm.sum(axis=1), 4.0 * kymo.sum(axis=1))
    assert smooth_kymograph(kymo, 1.0, 1.0) is kymo  # one bin: no smoothing
    # a pattern moving down at 0.2 U0 (0.06 a per sample): analyze_series measures V_c on
    # exactly this smoothed kymograph (default vc_bin = slab_height)
    t = np.arange(2000) * DT_SAMPLE
    z = (np.arange(80) + 0.5)[None, :]
    pattern = np.exp(-((((z + 0.2 * t[:, None]) % 80.0) - 40.0) ** 2) / 8.0)
    pattern += 0.3 * rng.random(pattern.shape)
    res = analyze_series(rng.random((2000, 20)), pattern, -0.3 * np.ones((2000, 1)), 80.0,
                         DT_SAMPLE, n_last=2000, kymo_input="kymograph")
    assert res["V_c"] == cluster_speed(smooth_kymograph(pattern, 1.0, 4.0), 1.0, DT_SAMPLE)
    assert res["V_c"] == pytest.approx(0.2, rel=0.02)
    with pytest.raises(ValueError, match="vc_bin"):
        smooth_kymograph(kymo, 1.0, -1.0)


def test_display_command_hides_the_output_directory(tmp_path):
    d = tmp_path / "runs"
    cmd = f"granviz reproduce --out {d} --seeds 5"
    assert display_command(cmd, d) == "granviz reproduce --out DIR --seeds 5"
    assert display_command(f"granviz reproduce --out={d}/ --seeds 5", str(d)) == \
        "granviz reproduce --out=DIR --seeds 5"
    assert display_command("granviz reproduce --out DIR", d) == "granviz reproduce --out DIR"


def _tiny(hydro="rpy", st=10.0, n=30, seed=0):
    return SimParams(st=st, n=n, hydro=hydro, seed=seed)


def test_ensure_run_resumes_and_extends_bitwise(tmp_path):
    params = _tiny("none", st=10.0, n=12, seed=4)
    ref = tmp_path / "ref.h5"
    run_to_file(params, 60.0, ref, progress=False, position_every=15.0)
    with RunFile(ref) as rf:
        ref_slab, ref_kymo = rf.slab_density, rf.kymograph

    # an interrupted run: killed by an exception after 100 samples (30 a/U0 flushed)
    path = tmp_path / "run.h5"
    part = str(path) + ".part"

    def stop(sim, i):
        if i == 130:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_to_file(params, 60.0, part, progress=False, position_every=15.0, flush_every=30.0,
                    callback=stop)
    assert not path.exists()
    res = ensure_run(params, 60.0, path)
    assert res["status"] == "resumed" and res["resumed_from"] == pytest.approx(30.0)
    assert path.exists() and not os.path.exists(part)
    with RunFile(path) as rf:
        assert rf.complete
        np.testing.assert_array_equal(rf.slab_density, ref_slab)
        np.testing.assert_array_equal(rf.kymograph, ref_kymo)

    # a finished file is skipped and left alone
    mtime = os.stat(path).st_mtime_ns
    assert ensure_run(params, 60.0, path)["status"] == "skipped"
    assert os.stat(path).st_mtime_ns == mtime
    # a longer t_end extends it, continuing the same trajectory
    assert ensure_run(params, 90.0, path)["status"] == "extended"
    ref2 = tmp_path / "ref2.h5"
    run_to_file(params, 90.0, ref2, progress=False, position_every=15.0)
    with RunFile(path) as a, RunFile(ref2) as b:
        assert a.complete and a.n_samples == b.n_samples == 301
        np.testing.assert_array_equal(a.slab_density, b.slab_density)
    # other parameters in the same file name: refused, file untouched
    with pytest.raises(ValueError, match="other parameters"):
        ensure_run(params.replace(seed=5), 90.0, path)


@pytest.fixture(scope="module")
def tiny_reproduction(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    res = reproduce(out, runs="abcde", seeds=2, t_end=150.0, workers=2, hydro="rpy",
                    progress=False, commands=["granviz reproduce --out DIR --t-end 150"])
    return out, res


def test_reproduce_writes_offline_report(tiny_reproduction):
    out, res = tiny_reproduction
    names = sorted(os.listdir(out))
    assert len([n for n in names if n.endswith(".h5")]) == 10
    assert not [n for n in names if n.endswith(".part")]
    text = (out / "report.html").read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    srcs = re.findall(r"src='([^']*)'", text)
    # nothing fetched from elsewhere: no URLs, no external src/href, no scripts
    # (base64 data may hold "//", so look at the text without the images)
    rest = re.sub(r"src='data:[^']*'", "", text)
    assert not re.search(r"https?:|//[a-z]|href=|url\(", rest, flags=re.I)
    assert not re.search(r"<(script|link|iframe|object)\b", rest, flags=re.I)
    assert len(srcs) == 2  # Fig. 1 and Fig. 2
    for src in srcs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]).startswith(PNG_SIGNATURE)
    assert "Not the paper's setting" in text  # 150 a/U0 with rpy is flagged
    for label in "bcd":
        assert f"<td>({label})</td>" in text


def test_reproduce_table2_json(tiny_reproduction):
    out, res = tiny_reproduction
    t = json.loads((out / "table2.json").read_text())
    assert t["schema"] == "granviz.table2"
    assert t["paper_setting"] is False
    assert t["settings"]["n_last"] == 256  # 501 samples -> largest power of two
    assert t["settings"]["hydro"] == "rpy" and t["settings"]["t_end"] == 150.0
    assert sorted(t["runs"]) == list("abcde")
    assert sorted(t["comparison"]) == list("bcd")
    for label, run in t["runs"].items():
        assert run["n_seeds"] == 2 and run["seeds"] == [0, 1]
        for q in ("V_c", "V_bar", "f_c_over_f0", "f_s_over_f0"):
            assert math.isfinite(run[q]["mean"]) and math.isfinite(run[q]["err"]), (label, q)
            assert len(run[q]["values"]) == 2
        assert 0.0 < run["V_bar"]["mean"] < 1.0
    for label in "bcd":
        run = t["runs"][label]
        assert math.isfinite(run["alpha"]["mean"]) and run["alpha"]["err"] > 0
        for q in QUANTITIES:
            c = t["comparison"][label][q]
            assert c["paper"] == PAPER_TABLE2[label][q]
            assert c["ours"] == run[q]["mean"]
            assert c["diff"] == pytest.approx(run[q]["mean"] - PAPER_TABLE2[label][q])
    md = table2_markdown(res["table"])
    assert "| (b) | alpha | -1.470 ± 0.030 |" in md
    # V_c: the kymograph smoothed over the 4 a slab height; the 1 a bins are a variant
    assert t["settings"]["vc_bin"] == 4.0 and t["settings"]["kymograph_bin"] == 1.0
    assert "| (b) | V_c | kymograph smoothed over 4 a (default) |" in md
    assert "| (b) | V_c | 1 a kymograph bins (no smoothing) |" in md
    assert "4 a slabs" not in md
    spec = plan_runs(out, runs="b", seeds=1, hydro="rpy")[0]
    with RunFile(spec.path) as rf:
        kymo = rf.kymograph[-256:]
    sens = t["runs"]["b"]["sensitivity"]
    assert sens["V_c_unsmoothed"]["values"][0] == pytest.approx(
        cluster_speed(kymo, 1.0, DT_SAMPLE), rel=1e-12)
    assert t["runs"]["b"]["V_c"]["values"][0] == pytest.approx(
        cluster_speed(smooth_kymograph(kymo, 1.0, 4.0), 1.0, DT_SAMPLE), rel=1e-12)


def test_reproduce_rerun_skips_finished_runs(tiny_reproduction, capsys):
    out, _ = tiny_reproduction
    stamps = {n: os.stat(out / n).st_mtime_ns for n in os.listdir(out) if n.endswith(".h5")}
    rc = cli.main(["reproduce", "--out", str(out), "--seeds", "2", "--t-end", "150",
                   "--hydro", "rpy", "--workers", "1", "--no-progress"])
    assert rc == 0
    assert "| (c) | V-bar (U0) | 0.310 |" in capsys.readouterr().out
    assert stamps == {n: os.stat(out / n).st_mtime_ns for n in stamps}
    # the quoted command names no path of this machine and no display-only option
    md = (out / "table2.md").read_text(encoding="utf-8")
    assert "    granviz reproduce --out DIR --seeds 2 --t-end 150 --hydro rpy\n" in md
    html_text = (out / "report.html").read_text(encoding="utf-8")
    for text in (md, html_text):
        assert str(out) not in text and "--workers" not in text


def test_cli_reproduce_bad_input(tmp_path, capsys):
    assert cli.main(["reproduce", "--out", str(tmp_path), "--runs", "b,z"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("granviz reproduce: error: runs must be among") and "\n" not in err
    assert cli.main(["reproduce", "--out", str(tmp_path), "--dt", "0.07", "--runs", "e",
                     "--t-end", "3", "--no-progress"]) == 2
    assert "dt" in capsys.readouterr().err
