"""granviz reproduce: the report, table2.json, reruns and bad input (granviz.paper.reproduce)."""

import base64
import json
import math
import os
import re

import pytest

from granviz import cli
from granviz.analysis.density import cluster_speed, smooth_kymograph
from granviz.paper.report import table2_markdown
from granviz.paper.reproduce import display_command, reproduce
from granviz.paper.table1 import PAPER_TABLE2, QUANTITIES, plan_runs
from granviz.runs.runfile import RunFile
from granviz.runs.sampling import DT_SAMPLE

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_display_command_hides_the_output_directory(tmp_path):
    d = tmp_path / "runs"
    cmd = f"granviz reproduce --out {d} --seeds 5"
    assert display_command(cmd, d) == "granviz reproduce --out DIR --seeds 5"
    assert display_command(f"granviz reproduce --out={d}/ --seeds 5", str(d)) == \
        "granviz reproduce --out=DIR --seeds 5"
    assert display_command("granviz reproduce --out DIR", d) == "granviz reproduce --out DIR"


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
