"""Table II statistics (granviz.paper.table2)."""

import math

import numpy as np
import pytest

from granviz.analysis.density import cluster_speed, smooth_kymograph
from granviz.analysis.spectra import analyze_series
from granviz.paper.report import table2_rows
from granviz.paper.table1 import QUANTITIES
from granviz.paper.table2 import compare_with_paper, transient_time
from granviz.runs.sampling import DT_SAMPLE


def _stat(mean, err):
    return {"mean": mean, "err": err}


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
