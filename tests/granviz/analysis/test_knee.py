"""The broken power-law knee fit and the 1/Lz verdict, on synthetic spectra with known knees."""

import math

import numpy as np
import pytest

from granviz.analysis.knee import (
    VERDICTS,
    broken_power_law,
    fit_knee,
    knee_over_records,
    knee_scaling,
    knee_verdict,
)

F0 = 1.0 / 4096
F = np.arange(1, 2049) * F0  # the one-sided grid of a 4096-sample record


@pytest.mark.parametrize("knee_over_f0", [10, 40, 200])
def test_noiseless_knee_and_slopes(knee_over_f0):
    fk = knee_over_f0 * F0
    fit = fit_knee(F, broken_power_law(F, fk, 3.0, -0.2, -1.5))
    # bias of the log-binned points: the bin that straddles the knee averages both
    # branches (24 bins over 3.3 decades, 0.14 dex wide); measured <= 0.0042 dex
    assert abs(fit.log10_f_k - math.log10(fk)) < 0.01
    assert fit.a_hi == pytest.approx(-1.5, abs=0.01)
    assert fit.a_lo == pytest.approx(-0.2, abs=0.02)
    assert fit.level == pytest.approx(3.0, rel=0.03)
    assert not fit.at_edge and fit.rms < 0.01


def test_knee_between_grid_points_exactly():
    # a knee on a bin centre in a model without binning bias: the fit is exact
    fk = 10 * F0
    fit = fit_knee(F, broken_power_law(F, fk, 1.0, 0.0, -1.5))
    assert abs(fit.log10_f_k - math.log10(fk)) < 1e-6
    assert fit.a_hi == pytest.approx(-1.5, abs=1e-6)


@pytest.mark.parametrize("knee_over_f0, max_err", [(10, 0.25), (40, 0.12), (200, 0.08)])
def test_noisy_knee_is_recovered(knee_over_f0, max_err):
    """Periodogram-like noise: each value times a Gamma(20) variate (20 averaged periodograms)."""
    rng = np.random.default_rng(1)
    fk = knee_over_f0 * F0
    s0 = broken_power_law(F, fk, 1.0, 0.0, -1.5)
    err = np.array([fit_knee(F, s0 * rng.gamma(20, 1 / 20, F.size)).log10_f_k - math.log10(fk)
                    for _ in range(20)])
    # measured with this seed: |mean| 0.008 / 0.003 / 0.009 dex, max 0.15 / 0.064 / 0.040
    assert abs(err.mean()) < 0.03
    assert np.max(np.abs(err)) < max_err


def test_no_knee_lands_on_the_edge():
    # a pure power law has no knee inside the range
    fit = fit_knee(F, broken_power_law(F, F0, 1.0, -1.5, -1.5))
    assert fit.a_lo == pytest.approx(-1.5, abs=1e-6) and fit.a_hi == pytest.approx(-1.5, abs=1e-6)


def test_knee_over_records_is_mean_and_standard_error():
    rng = np.random.default_rng(2)
    fk = 30 * F0
    s0 = broken_power_law(F, fk, 1.0, 0.0, -1.4)
    recs = [(F, s0 * rng.gamma(10, 0.1, F.size)) for _ in range(5)]
    out = knee_over_records(recs)
    lk = np.array([fit_knee(f, s).log10_f_k for f, s in recs])
    assert out["n"] == 5
    assert out["log10_f_k"] == pytest.approx(lk.mean(), abs=1e-12)
    assert out["log10_f_k_err"] == pytest.approx(lk.std(ddof=1) / math.sqrt(5), abs=1e-12)
    assert abs(out["log10_f_k"] - math.log10(fk)) < 3 * out["log10_f_k_err"] + 0.01


def test_knee_scaling_recovers_a_slope():
    lz = np.array([80, 160, 320, 640, 1280.0])
    y = 0.5 - 1.0 * np.log10(lz)
    out = knee_scaling(lz, y, np.full(5, 0.05))
    assert out["slope"] == pytest.approx(-1.0, abs=1e-12)
    assert out["intercept"] == pytest.approx(0.5, abs=1e-12)
    # exact data: chi2 = 0, so the error is the weighted-least-squares one
    x = np.log10(lz)
    expected = 0.05 / math.sqrt(((x - x.mean()) ** 2).sum())
    assert out["slope_err"] == pytest.approx(expected, rel=1e-9)


def test_knee_scaling_with_a_vanishing_error():
    # two seeds on one binned point: an error of 1e-17 dex must not make the fit singular
    out = knee_scaling([80.0, 160.0, 320.0], [-2.0, -2.3, -2.6], [1e-17, 0.05, 0.05])
    assert out["slope"] == pytest.approx(-0.3 / math.log10(2), abs=1e-9)


def _knees(rule, rng, err=0.04):
    lz = np.array([80, 160, 320, 640, 1280.0])
    vc = 0.1
    if rule == "periodic":
        fk = 0.5 * vc / lz
    else:  # crossover: set by the cell up to 320 a, then an intrinsic length of 320 a
        fk = 0.5 * vc / np.minimum(lz, 320.0)
    y = np.log10(fk) + rng.normal(0, err, lz.size)
    return lz, y, np.full(lz.size, err)


def _y(rule, err):
    lz, y, e = _knees(rule, np.random.default_rng(0), err=0.0)
    return lz, y, np.full(lz.size, err)


def test_verdict_periodicity_for_knees_moving_as_one_over_lz():
    v = knee_verdict(*_y("periodic", 0.04))
    assert v["verdict"] == "periodicity", v["reason"]
    assert v["all"]["slope"] == pytest.approx(-1.0, abs=1e-9)
    # with noise of the stated size: a 2-sigma rule errs in ~5 % of draws per test;
    # seeded draws, measured: 10 of 10 right
    rng = np.random.default_rng(3)
    right = [knee_verdict(*_knees("periodic", rng))["verdict"] == "periodicity"
             for _ in range(10)]
    assert sum(right) >= 9


def test_verdict_intrinsic_for_knees_that_settle():
    v = knee_verdict(*_y("settle", 0.04))
    assert v["verdict"] == "intrinsic", v["reason"]
    assert v["settled_log10_f_k"] == pytest.approx(math.log10(0.5 * 0.1 / 320), abs=1e-9)
    assert v["settled_log10_f_k_err"] == pytest.approx(0.04 / math.sqrt(3), rel=1e-9)
    rng = np.random.default_rng(4)
    # seeded draws, measured: 9 of 10 right
    right = [knee_verdict(*_knees("settle", rng))["verdict"] == "intrinsic" for _ in range(10)]
    assert sum(right) >= 8


def test_verdict_undecided_with_wide_errors_or_one_length():
    rng = np.random.default_rng(5)
    lz, y, _ = _knees("periodic", rng, err=0.01)
    v = knee_verdict(lz[:3], y[:3], np.full(3, 2.0))
    assert v["verdict"] == "undecided"
    # two lengths one decade apart in slope from -1 are not enough: n_long = 3 needed
    v2 = knee_verdict([80.0, 160.0], [-2.86, -2.88], [0.01, 0.01])
    assert v2["verdict"] == "undecided" and v2["all"]["slope"] == pytest.approx(
        -0.02 / math.log10(2), abs=1e-9)
    v1 = knee_verdict([80.0], [-3.0], [0.1])
    assert v1["verdict"] == "undecided" and v1["all"] is None
    assert set(VERDICTS) == {"periodicity", "intrinsic", "undecided"}


def test_bad_input_is_one_line_value_error():
    with pytest.raises(ValueError, match="same shape|one shape"):
        fit_knee(F, F[:-1])
    with pytest.raises(ValueError, match="positive"):
        fit_knee(F, -np.ones_like(F))
    with pytest.raises(ValueError, match="f_lo < f_hi"):
        fit_knee(F, np.ones_like(F), f_lo=0.1, f_hi=0.01)
    with pytest.raises(ValueError, match="populated bins"):
        fit_knee(F[:4], np.ones(4))
    with pytest.raises(ValueError, match="2 distinct lengths"):
        knee_scaling([80.0, 80.0], [1.0, 1.0], [0.1, 0.1])
    with pytest.raises(ValueError, match="n_long"):
        knee_verdict([80.0, 160.0], [1.0, 0.7], [0.1, 0.1], n_long=1)
