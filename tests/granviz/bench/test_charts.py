"""granviz/bench/charts.py: ``run_charts`` writes the four charts, the fidelity table and a summary."""

import pytest

from granviz.bench import charts

from .conftest import CHARTS


def test_every_chart_is_written_as_png_and_json(bench_dir, load):
    for name in CHARTS:
        png = (bench_dir / f"{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000
        load(name)
    summary = load("summary")
    assert summary["quick"] is True and summary["repeats"] == 2
    assert {f"{c}.png" for c in CHARTS} | {f"{c}.json" for c in CHARTS} <= set(summary["files"])
    assert "fidelity.json" in summary["files"]
    assert set(summary["seconds"]) == set(CHARTS) | {"total"}
    assert summary["threads"].startswith("BLAS and OpenMP limited to 1 thread")
    # the 1 % choice of the summary is the fidelity table's
    choice = summary["choice_1pct"]
    rows = load("fidelity")["rows"]
    ok = [r for r in rows if r["vbar_err_bound"] <= 0.01]
    assert choice["cost_us"] == min(r["cost_us"] for r in ok)


def test_public_names_of_the_chart_modules_are_re_exported():
    for name in charts.__all__:
        assert hasattr(charts, name), name


@pytest.mark.parametrize("repeats", [0, -3])
def test_repeats_below_one_is_refused(tmp_path, repeats):
    with pytest.raises(ValueError, match="repeats must be >= 1"):
        charts.run_charts(str(tmp_path), quick=True, repeats=repeats)
    assert not any(tmp_path.iterdir())
