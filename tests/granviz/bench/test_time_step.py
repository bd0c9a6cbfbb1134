"""granviz/bench/time_step.py: chart 2, the relaxation error against dt."""

import math

import numpy as np
import pytest

from granviz.bench import time_step


@pytest.mark.parametrize("st,amp,omega", [(0.1, 0.0, 0.0), (10.0, 0.3, 2 * math.pi / 20),
                                          (100.0, 0.3, 2 * math.pi / 20)])
def test_analytic_relaxation_solves_the_relaxation_equation(st, amp, omega):
    # St' dv/dt = v_t(t) - v with v(0) = 0: checked by central differences
    v = time_step._analytic_relaxation
    assert v(0.0, st, amp, omega) == pytest.approx(0.0, abs=1e-15)
    for t in (0.05, 1.0, 7.3, 40.0):
        h = 1e-5 * max(st, 1.0)
        dvdt = (v(t + h, st, amp, omega) - v(t - h, st, amp, omega)) / (2 * h)
        vt = -1.0 + amp * math.sin(omega * t)
        assert st * dvdt == pytest.approx(vt - v(t, st, amp, omega), abs=1e-7)


def test_euler_diverges_past_two_st_and_the_exact_update_does_not():
    # constant v_t: Euler multiplies the error by (1 - dt/St') per step, 100 steps at least
    err, div = time_step._integrate("euler", 1.0, 2.5, 20.0, 0.0, 0.0)
    assert div and err == 1e8
    err, div = time_step._integrate("euler", 1.0, 1.8, 20.0, 0.0, 0.0)
    assert not div and err <= 1.0
    err, div = time_step._integrate("exact", 1.0, 50.0, 20.0, 0.0, 0.0)
    assert not div and err < 1e-12


def test_time_step_chart_shows_euler_diverging_and_the_exact_update_bounded(load):
    ts = load("time_step")
    assert ts["limits"]["euler"] == 2.0
    for case in ("constant", "varying"):
        for st in ts["st"]:
            d = ts["cases"][case][str(st)]
            ratio = np.array(d["dt"]) / st
            euler = d["euler"]
            for r, e, div in zip(ratio, euler["error"], euler["diverged"]):
                if e is None:
                    continue
                if r > 4.0:
                    assert div, (case, st, r)
                if r < 1.5 and case == "constant":
                    # |1 - dt/St'| < 1: the error decays, stays below v_t
                    assert e < 1.0
            exact = [e for e in d["exact"]["error"] if e is not None]
            assert not any(d["exact"]["diverged"])
            if case == "constant":
                assert max(exact) < 1e-12      # exact for a constant v_t
            else:
                assert max(exact) < 2 * 0.3 + 0.05  # bounded by the v_t swing
