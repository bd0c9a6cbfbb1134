"""granviz/bench/scaling.py: chart 3, cost per step against N and the iterative solve."""

import math

import numpy as np

from granviz.bench import scaling

PARTS = ("mobility", "lubrication", "solve", "collisions")


def test_fit_exponent_recovers_a_power_law():
    n = np.array([15.0, 30.0, 60.0, 120.0])
    p, c = scaling._fit_exponent(n, 3.5 * n ** 2.25)
    assert abs(p - 2.25) < 1e-12 and abs(c - 3.5) < 1e-10
    # non-positive and non-finite times are left out; fewer than two points: no fit
    p, c = scaling._fit_exponent([10, 20, 40, 80], [0.0, 2.0, np.nan, 8.0])
    assert abs(p - 1.0) < 1e-12
    assert all(math.isnan(x) for x in scaling._fit_exponent([10, 20], [1.0, -1.0]))


def test_scaling_json_holds_finite_costs_split_into_parts(load):
    sc = load("scaling")
    assert sc["n"] == [15, 30, 60]
    for hydro in ("none", "rpy", "sd"):
        rows = sc["hydro"][hydro]
        assert [d["n"] for d in rows] == sc["n"]
        for d in rows:
            assert d["total_us"] > 0 and d["other_us"] >= 0
            assert d["lz"] == 80.0 * d["n"] / 30.0  # area fraction of run (b)
            parts = sum(d[k + "_us"] for k in PARTS)
            assert parts <= 1.05 * d["total_us"]
        assert math.isfinite(sc["fits"][hydro]["total"]["exponent"])
    # only sd has lubrication and a solve
    for d in sc["hydro"]["none"]:
        assert d["lubrication_us"] == 0.0 and d["solve_us"] == 0.0
    assert all(d["solve_us"] > 0 for d in sc["hydro"]["sd"])


def test_gmres_reproduces_the_dense_solve(load):
    sc = load("scaling")
    assert [d["n"] for d in sc["iterative"]] == [60]  # quick: the sd run of N >= 60
    for d in sc["iterative"]:
        assert d["info"] == 0 and d["max_abs_diff"] < 1e-6
        assert d["iterations"] > 0 and d["lub_nnz"] > 0
    assert sc["verdict"]["solve_exponent"] == sc["fits"]["sd"]["solve"]["exponent"]
