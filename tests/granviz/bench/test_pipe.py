"""granviz bench pipe: its table and chart from a result (no timing is asserted)."""

import io

import numpy as np

from granviz.bench import pipe as bench_pipe


def _fake(ns=(30, 300, 3840)):
    def row(n, scale):
        return {"n": n, "lz": n / 0.375, "total_us": scale * n, "mobility_us": 0.1 * n,
                "lubrication_us": 0.01 * n, "solve_us": 0.5 * scale * n,
                "collisions_us": 0.2 * n, "iterations": 1, "residual": 1e-14}
    return {"density": 0.375, "repeats": 1,
            "pipe": {"sd": [row(n, 20.0) for n in ns], "rpy": [row(n, 1.0) for n in ns]},
            "dense": {"sd": [row(30, 2.0)], "rpy": [row(30, 0.5)]},
            "per_sphere_ratio_3840_300": 1.0, "per_sphere_ratio_3840_300_hydro_only": 1.0}


def test_table_lists_every_length_and_marks_missing_dense_points():
    out = io.StringIO()
    bench_pipe.print_table(_fake(), out)
    lines = out.getvalue().splitlines()
    rows = [ln for ln in lines if ln.split() and ln.split()[0].isdigit()]
    assert [int(r.split()[0]) for r in rows] == [30, 300, 3840]
    assert rows[-1].split()[-1] == "-"  # no dense point at N = 3840
    assert "N = 3840 against N = 300: 1.00x" in out.getvalue()


def test_chart_is_written(tmp_path):
    path = bench_pipe.plot(_fake(), str(tmp_path / "pipe.png"))
    from matplotlib.image import imread
    img = imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert np.std(img[..., :3]) > 0.05  # not blank


def test_pipe_step_reports_parts_iterations_and_residual():
    r = bench_pipe.pipe_step(120, 320.0, "sd", repeats=1, steps=2)
    assert r["iterations"] >= 1 and r["residual"] <= 1e-10
    assert r["total_us"] >= r["solve_us"] > 0.0 and r["cpu_us"] > 0.0
    # the solve's parts are timed inside it
    sub = sum(r[k + "_us"] for k in ("assemble", "factor", "iterate", "fallback"))
    assert 0.5 * r["solve_us"] < sub <= r["solve_us"]
    assert r["served"] == {"skyline": 2}
    assert 20.0 < r["z_cut"] < 30.0
