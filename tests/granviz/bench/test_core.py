"""granviz/bench/core.py: the figures of ``granviz bench core`` (no timing asserted).

``compile_time`` is not run here: it starts two interpreters with a fresh
numba cache (minutes on 2 cores).
"""

import math

import pytest

from granviz.bench import core
from sim import SimParams


def test_vbar_of_free_draining_spheres_is_the_single_sphere_speed():
    # hydro none: every sphere relaxes to v_z = -U0 (1 - exp(-t/St')), St' = 10;
    # at t = 200 the rest is exp(-20) = 2e-9, and equal speeds never collide
    v = core.vbar_of(SimParams.preset("b", hydro="none"), t_end=210.0, t_skip=200.0)
    assert abs(v - 1.0) < 1e-8


def test_dt_convergence_paired_is_zero_at_the_smallest_dt_and_small_above():
    rows = core.dt_convergence_paired(dts=(0.05, 0.1), n_windows=2, window=3.0, spacing=3.0,
                                      t_start=5.0)
    assert [r["dt"] for r in rows] == [0.1, 0.05]  # largest first
    assert rows[-1]["rel_diff_to_smallest"] == 0.0 and rows[-1]["rel_diff_err"] == 0.0
    # windows of 3 a/U0 from the same states: dt 0.1 against 0.05 differ by
    # 6e-5 (measured); unpaired windows would differ by the scatter between states
    assert abs(rows[0]["rel_diff_to_smallest"]) < 1e-3
    assert 0.0 < rows[0]["vbar"] < 1.0


def test_plain_ratio_compares_the_same_velocities():
    r = core.plain_ratio("rpy", n=12, repeats=1)
    assert r["plain_us"] > 0 and r["fast_us"] > 0
    assert r["ratio"] == pytest.approx(r["plain_us"] / r["fast_us"])
    # the fast path interpolates the mobility table (spacing 0.1): measured
    # 1.9e-7 here against the direct sum of the plain way
    assert r["max_abs_diff"] < 2e-6


def test_step_breakdown_reports_every_part():
    b = core.step_breakdown("sd", n=12, steps=20, repeats=2, warm=10)
    assert set(b) == {"total", "profiled", "mobility", "lubrication", "solve", "collisions"}
    assert all(math.isfinite(v) and v >= 0 for v in b.values())
    # the parts are timed inside the profiled blocks; with 2 repeats each
    # median is a mean, so the sum of the parts' medians cannot exceed the total's
    assert sum(b[k] for k in ("mobility", "lubrication", "solve", "collisions")) <= b["profiled"]
