"""The paper's constants, run length and Table I runs (granviz.paper.table1)."""

import math
import os

import pytest

from granviz.paper.table1 import (
    DEFAULT_T_END,
    KYMO_T_MAX,
    N_LAST,
    PAPER_TABLE2,
    TRANSIENT_ALLOWANCE,
    default_t_end,
    plan_runs,
)
from granviz.runs.sampling import DT_SAMPLE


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


def test_plan_runs_names_the_resting_threshold_where_it_acts(tmp_path):
    specs = plan_runs(tmp_path, runs="a,b,e", seeds=1, rest_speed=0.01)
    assert [s.params.rest_speed for s in specs] == [0.01, 0.01, 0.01]
    # resting acts only at finite St' > 0: (a) is St' = 0 and (e) St' = inf
    names = [os.path.basename(s.path) for s in specs]
    dt = specs[0].params.dt
    ov = specs[1].params.rest_overlap  # SimParams' default, > 0: deferred rests
    assert ov > 0
    assert names == [f"a_sd_dt{dt:g}_seed0.h5", f"b_sd_dt{dt:g}_rest0.01_ov{ov:g}_seed0.h5",
                     f"e_sd_dt{dt:g}_seed0.h5"]
    off = plan_runs(tmp_path, runs="b", seeds=1, rest_speed=0.0)[0]
    assert os.path.basename(off.path) == f"b_sd_dt{dt:g}_seed0.h5"
    at_once = plan_runs(tmp_path, runs="b", seeds=1, rest_overlap=0.0)[0]
    assert at_once.params.rest_overlap == 0.0
    assert os.path.basename(at_once.path) == f"b_sd_dt{dt:g}_rest0.01_seed0.h5"
    with pytest.raises(ValueError, match="rest_overlap"):
        plan_runs(tmp_path, runs="b", seeds=1, rest_overlap=-1.0)
    with pytest.raises(ValueError, match="rest_speed"):
        plan_runs(tmp_path, runs="b", seeds=1, rest_speed=-1.0)
