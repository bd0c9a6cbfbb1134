"""``granviz bench collisions``: its rows, seeds and bad input (no timing here)."""

import pytest

from granviz.bench.collisions import WINDOW, rows, time_row
from granviz.cli import main


def test_seeds_repeat_the_dense_rows_and_keep_runs_a_to_e_at_seed_0():
    one = rows(quick=True)
    assert [n for n, _, _ in one][:3] == ["St'=10 N=60 6x2x80 dt0.1", "St'=1 N=60 6x2x80 dt0.1",
                                          "St'=10 N=120 6x2x320 dt0.3"]
    three = rows(quick=True, seeds=3)
    assert len(three) == len(one) + 6
    dense = [(n, p) for n, p, _ in three if " seed " in n]
    assert [p.seed for _, p in dense] == [0, 1, 2] * 3
    assert dense[5][0] == "St'=1 N=60 6x2x80 dt0.1 seed 2" and dense[5][1].st == 1.0
    # the seeds differ only in the seed
    a, b = dense[6][1].to_dict(), dense[8][1].to_dict()
    assert {k for k in a if a[k] != b[k]} == {"seed"}
    papers = [(n, p) for n, p, _ in three if n.startswith("run (")]
    assert [n for n, _ in papers] == [f"run ({x})" for x in "abcde"]
    assert all(p.seed == 0 for _, p in papers)
    # quick rows are a quarter as long, in whole windows, and never shorter than one
    assert all(t % WINDOW == 0 and t >= WINDOW for _, _, t in three)
    assert rows(rest_speed=0.05, seeds=2)[3][1].rest_speed == 0.05


@pytest.mark.parametrize("argv, msg", [
    (["--seeds", "0"], "seeds must be >= 1, got 0"),
    (["--rest-speed", "-1"], "rest_speed must be >= 0"),
])
def test_bad_seeds_or_rest_speed_is_one_line_before_anything_runs(tmp_path, capsys, argv, msg):
    out = tmp_path / "c.json"
    assert main(["bench", "collisions", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and "\n" not in err and not out.exists()


def test_out_may_be_a_directory_and_a_file_in_the_way_is_one_line(tmp_path, capsys):
    from granviz.bench.collisions import out_path

    assert out_path(str(tmp_path)) == str(tmp_path / "collisions.json")
    assert out_path(str(tmp_path / "new" / "c.json")) == str(tmp_path / "new" / "c.json")
    blocker = tmp_path / "f"
    blocker.write_text("x")
    assert main(["bench", "collisions", "--quick", "--out", str(blocker / "c.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "is a file, not a directory" in err and "\n" not in err
    assert blocker.read_text() == "x"


def test_a_row_reports_its_windows_against_the_first():
    from sim import SimParams

    p = SimParams(st=10.0, n=12, hydro="none", seed=1)
    r = time_row(p, 2 * WINDOW)
    # one step compiles outside the timing, then whole windows
    assert [w["t"] for w in r["windows"]] == pytest.approx([p.dt + WINDOW, p.dt + 2 * WINDOW])
    assert r["ratio_cpu"] == pytest.approx(
        max(w["cpu_s"] for w in r["windows"]) / r["windows"][0]["cpu_s"])
    assert r["ratio"] >= 1.0 and r["repairs"] == 0 and r["cap_hits"] == 0
