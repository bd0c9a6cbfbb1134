"""Tests of granviz.analysis.spectra: windows, slab spectra, alpha and its error."""

import math

import numpy as np
import pytest
import scipy.signal

from granviz.analysis.density import kymograph, slab_density
from granviz.analysis.spectra import (AlphaFit, alpha_with_error, analyze_series, fit_alpha,
                             slab_spectrum, triangular_window, window)

DT = 0.3
LZ = 80.0


def power_law_noise(rng, n, n_slabs, alpha, common=0.7):
    """(n, n_slabs) series with PSD ~ f^-alpha: white Gaussian noise shaped in
    Fourier space, generated twice as long as needed so that the record is
    not periodic.  A fraction ``common`` of the amplitude is shared by all
    slabs, so the slabs are correlated as in a real run."""
    length = 2 * n
    k = np.arange(length // 2 + 1, dtype=float)
    amp = np.zeros_like(k)
    amp[1:] = k[1:] ** (-alpha / 2.0)

    def shaped(cols):
        white = (rng.normal(size=(k.size, cols)) + 1j * rng.normal(size=(k.size, cols)))
        return np.fft.irfft(white * amp[:, None], n=length, axis=0)[-n:]

    return common * shaped(1) + (1.0 - common) * shaped(n_slabs)


# ---------------------------------------------------------------------------
# windows
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 5, 8, 64, 16384])
def test_triangular_window_against_formulas(n):
    # NR 1st ed. spctrm: FACM = M - 0.5, FACP = 1/(M + 0.5), w = 1 - |(j - FACM) FACP|
    ed1 = [1.0 - abs((j - (n - 1) / 2.0) / ((n + 1) / 2.0)) for j in range(n)]
    # NR 2nd ed. eq. (13.4.13): w_j = 1 - |(j - N/2)/(N/2)|
    ed2 = [1.0 - abs((j - n / 2.0) / (n / 2.0)) for j in range(n)]
    np.testing.assert_allclose(triangular_window(n), ed1, rtol=0, atol=1e-15)
    np.testing.assert_allclose(triangular_window(n, edition=2), ed2, rtol=0, atol=1e-15)
    w1 = triangular_window(n)
    np.testing.assert_allclose(w1, w1[::-1], atol=1e-15)  # symmetric about (n-1)/2
    assert w1[0] == pytest.approx(2.0 / (n + 1))
    assert triangular_window(n, edition=2)[0] == 0.0
    if n % 2 == 0:
        assert triangular_window(n, edition=2)[n // 2] == 1.0
    assert np.max(np.abs(w1 - triangular_window(n, edition=2))) <= 2.0 / (n + 1) + 1e-15


def test_window_names():
    n = 256
    np.testing.assert_array_equal(window("triangular", n), triangular_window(n))
    np.testing.assert_array_equal(window("parzen-nr", n), triangular_window(n))
    np.testing.assert_array_equal(window("bartlett-nr2", n), triangular_window(n, 2))
    cubic = window("parzen-cubic", n)
    np.testing.assert_allclose(cubic, scipy.signal.windows.parzen(n, sym=False))
    # scipy's Parzen is the cubic one, not NR's: they differ by far more than rounding
    assert np.max(np.abs(cubic - triangular_window(n))) > 0.1
    np.testing.assert_allclose(window("hann", n), scipy.signal.windows.hann(n, sym=False))
    np.testing.assert_array_equal(window("none", n), np.ones(n))
    np.testing.assert_array_equal(window(n=8), triangular_window(8))
    with pytest.raises(ValueError, match="window"):
        window("welch", n)
    with pytest.raises(ValueError, match="n"):
        window("hann", 0)
    with pytest.raises(ValueError, match="edition"):
        triangular_window(8, edition=3)


# ---------------------------------------------------------------------------
# spectrum
# ---------------------------------------------------------------------------

def test_sinusoid_peaks_in_its_bin():
    n = 4096
    t = np.arange(n) * DT
    f0 = 1.0 / (n * DT)
    phases = np.linspace(0.0, 2.0 * math.pi, 20, endpoint=False)
    for k_true in (37.0, 37.3, 500.0):
        x = np.sin(2 * math.pi * k_true * f0 * t[:, None] + phases[None, :]) + 5.0
        f, S = slab_spectrum(x, DT, n_last=n)
        np.testing.assert_array_equal(f, np.arange(1, n // 2 + 1))
        assert f[np.argmax(S)] == round(k_true)
    # power of a unit sine (mean square 1/2) sums to 1/2 with any window
    for name in ("triangular", "hann", "none"):
        x = np.sin(2 * math.pi * 37.0 * f0 * t)
        f, S = slab_spectrum(x, DT, n_last=n, window=name)
        assert np.sum(S) * f0 == pytest.approx(0.5, rel=0.01)


def test_white_noise_level_is_one_sided_psd():
    rng = np.random.default_rng(5)
    sigma = 2.0
    x = rng.normal(0.0, sigma, size=(16384, 20))
    f, S = slab_spectrum(x, DT)
    assert f.size == 8192 and f[-1] == 8192
    # one-sided PSD of white noise: 2 sigma^2 dt, flat
    assert np.mean(S) == pytest.approx(2 * sigma ** 2 * DT, rel=0.02)
    assert np.mean(S[:4096]) == pytest.approx(np.mean(S[4096:]), rel=0.05)


def test_slab_spectrum_uses_last_samples_and_checks_input():
    rng = np.random.default_rng(6)
    x = rng.normal(size=(5000, 3))
    f, S = slab_spectrum(x, DT, n_last=1024)
    _, S_tail = slab_spectrum(x[-1024:], DT, n_last=1024)
    np.testing.assert_array_equal(S, S_tail)
    f_all, _ = slab_spectrum(x[:1001], DT, n_last=None)
    assert f_all[-1] == 500
    with pytest.raises(ValueError, match=r"5000 samples.*16384"):
        slab_spectrum(x, DT)
    with pytest.raises(ValueError, match="n_last"):
        slab_spectrum(x, DT, n_last=1023)
    with pytest.raises(ValueError, match="dt_sample"):
        slab_spectrum(x, -DT, n_last=1024)
    bad = x.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match="series"):
        slab_spectrum(bad, DT, n_last=1024)
    with pytest.raises(ValueError, match="series"):
        slab_spectrum(np.zeros((10, 2, 2)), DT, n_last=4)
    with pytest.raises(ValueError, match="window"):
        slab_spectrum(x, DT, n_last=1024, window="parzen")


# ---------------------------------------------------------------------------
# alpha
# ---------------------------------------------------------------------------

def test_fit_alpha_exact_power_law():
    f = np.arange(1.0, 8193.0)
    S = 3.0 * f ** -1.4
    fit = fit_alpha(f, S, 8.0, 350.0)
    assert isinstance(fit, AlphaFit)
    # bin means of logs lie exactly on the line, however sparse the low bins
    assert fit.alpha == pytest.approx(-1.4, abs=1e-12)
    assert fit["alpha"] == fit.alpha
    assert fit.intercept == pytest.approx(math.log10(3.0), abs=1e-12)
    assert fit.alpha_err < 1e-10 and fit.err_method == "regression"
    assert 3 <= fit.n_bins <= 20 and fit.n_bins_requested == 20
    assert (fit.f_lo, fit.f_hi) == (8.0, 350.0)
    assert set(fit.to_dict()) >= {"alpha", "alpha_err", "intercept", "f_lo", "f_hi", "n_bins"}


def test_fit_alpha_with_segments():
    rng = np.random.default_rng(7)
    f = np.arange(1.0, 2049.0)
    segs = [(f, f ** -1.4 * rng.exponential(size=f.size)) for _ in range(4)]
    fit = fit_alpha(f, f ** -1.4, 4.0, 400.0, segments=segs)
    assert fit.err_method == "segments" and fit.alpha_segments.size == 4
    assert fit.alpha_err == pytest.approx(np.std(fit.alpha_segments, ddof=1) / 2.0)
    assert fit.alpha_mean == pytest.approx(-1.4, abs=4 * fit.alpha_err)


@pytest.mark.parametrize("args, word", [
    ((np.arange(1.0, 100.0), np.ones(99), 50.0, 20.0), "f_lo"),
    ((np.arange(1.0, 100.0), np.ones(99), 20.0, 20.0), "f_lo"),
    ((np.arange(1.0, 100.0), np.ones(98), 2.0, 20.0), "S"),
    ((np.arange(1.0, 100.0), np.r_[np.ones(98), np.nan], 2.0, 20.0), "S"),
    ((np.arange(1.0, 100.0), -np.ones(99), 2.0, 20.0), "S"),
    ((np.arange(1.0, 100.0), np.ones(99), -2.0, 20.0), "f_lo"),
    ((np.arange(1.0, 100.0), np.ones(99), 2.0, 2.5), "bin"),
])
def test_fit_alpha_bad_input(args, word):
    with pytest.raises(ValueError, match=word):
        fit_alpha(*args)


def test_alpha_of_power_law_noise_with_coverage():
    # 1/f^1.4 noise in 20 correlated slabs, the paper's record length and range
    alphas, errs = [], []
    for seed in range(10):
        x = power_law_noise(np.random.default_rng(100 + seed), 16384, 20, alpha=1.4)
        res = alpha_with_error(x, DT, 8.0, 350.0)
        assert res["method"] == "segments" and res["n_pieces"] == 4
        assert res["f0"] == pytest.approx(1.0 / (16384 * DT))
        assert res["alpha"] == pytest.approx(np.mean(res["alpha_pieces"]))
        alphas.append(res["alpha"])
        errs.append(res["alpha_err"])
    alphas, errs = np.array(alphas), np.array(errs)
    # each seed: within 3.2 errors (Student-t, 3 dof, two-sided 95 %)
    assert np.all(np.abs(alphas + 1.4) < 3.2 * errs)
    # coverage of +-2 errors: nominal 86 % for t with 3 dof
    assert np.mean(np.abs(alphas + 1.4) < 2 * errs) >= 0.6
    # the error is neither absurdly small nor large against the true scatter
    ratio = np.std(alphas, ddof=1) / np.sqrt(np.mean(errs ** 2))
    assert 0.5 < ratio < 2.0
    assert np.mean(alphas) == pytest.approx(-1.4, abs=0.05)
    assert 0.01 < np.mean(errs) < 0.2


def test_alpha_of_white_noise_is_zero():
    alphas = []
    for seed in range(5):
        x = np.random.default_rng(seed).normal(size=(16384, 20))
        res = alpha_with_error(x, DT, 8.0, 350.0)
        assert abs(res["alpha"]) < 3.2 * res["alpha_err"]
        assert abs(res["alpha_full"]) < 0.1
        alphas.append(res["alpha"])
    assert abs(np.mean(alphas)) < 0.02


def test_alpha_from_independent_records():
    rng = np.random.default_rng(9)
    records = [power_law_noise(rng, 4096, 5, alpha=1.4) for _ in range(4)]
    res = alpha_with_error(records, DT, 2.0, 300.0, n_last=4096)
    assert res["method"] == "records" and res["n_pieces"] == 4
    assert res["alpha"] == pytest.approx(-1.4, abs=3.2 * res["alpha_err"])
    with pytest.raises(ValueError, match="f_lo_over_f0"):
        alpha_with_error(records, DT, 300.0, 2.0, n_last=4096)
    with pytest.raises(ValueError, match="n_segments"):
        alpha_with_error(records[0], DT, 2.0, 300.0, n_last=4096, n_segments=1)


# ---------------------------------------------------------------------------
# analyze_series
# ---------------------------------------------------------------------------

@pytest.fixture
def synthetic_run():
    """A cluster of 20 spheres moving down at 0.12 and 10 faster spheres at
    0.4, sampled every 0.3 for 4096 samples: (z, v_z)."""
    rng = np.random.default_rng(10)
    n = 4096
    t = np.arange(n)[:, None] * DT
    speeds = np.r_[np.full(20, 0.12), np.full(10, 0.4)]
    z0 = np.r_[30.0 + rng.normal(0, 3.0, 20), rng.uniform(0, LZ, 10)]
    z = z0[None, :] - speeds[None, :] * t + rng.normal(0, 0.3, (n, 30))
    vz = np.broadcast_to(-speeds, (n, 30))
    return z, vz


def test_analyze_series_table_ii_numbers(synthetic_run):
    z, vz = synthetic_run
    slabs = slab_density(z, LZ, n_slabs=20)
    res = analyze_series(slabs, z, vz, LZ, DT, n_last=4096, kymo_input="positions")
    v_bar = (20 * 0.12 + 10 * 0.4) / 30
    f0 = 1.0 / (4096 * DT)
    assert res["V_bar"] == pytest.approx(v_bar, rel=1e-12)
    assert res["V_c"] == pytest.approx(0.12, rel=0.01)
    assert res["f0"] == pytest.approx(f0)
    assert res["f_c_over_f0"] == pytest.approx(res["V_c"] / LZ / f0, rel=1e-12)
    assert res["f_s_over_f0"] == pytest.approx(v_bar / 4.0 / f0, rel=1e-12)
    assert np.isfinite(res["alpha"]) and res["alpha_err"] > 0
    assert np.isfinite(res["alpha_full"])
    assert res["S"].shape == res["f_over_f0"].shape == (2048,)
    # the same from positions (T, N, 3) and from a kymograph
    pos = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=2)
    vel = np.stack([np.zeros_like(vz), np.zeros_like(vz), vz], axis=2)
    res3 = analyze_series(slabs, pos, vel, LZ, DT, n_last=4096)
    assert res3["V_c"] == res["V_c"] and res3["alpha"] == res["alpha"]
    resk = analyze_series(slabs, kymograph(z, LZ), vz, LZ, DT, n_last=4096)
    assert resk["V_c"] == res["V_c"]


def test_analyze_series_without_moving_pattern_has_no_alpha():
    n = 1024
    rng = np.random.default_rng(11)
    # a frozen uniform lattice: a static pattern, V_c = 0
    z = np.tile(np.arange(30) * LZ / 30, (n, 1))
    slabs = slab_density(z, LZ) + 1e-3 * rng.normal(size=(n, 20))
    res = analyze_series(slabs, z, np.zeros((n, 30)), LZ, DT, n_last=n,
                         kymo_input="positions")
    assert res["V_c"] == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(res["alpha"]) and "no downward" in res["note"]
    # positions uncorrelated from frame to frame: no pattern to follow at all
    z = rng.uniform(0, LZ, size=(n, 30))
    res = analyze_series(slab_density(z, LZ), z, np.zeros((n, 30)), LZ, DT, n_last=n,
                         kymo_input="positions")
    assert math.isnan(res["V_c"]) and math.isnan(res["alpha"]) and res["note"]


def test_analyze_series_refuses_ambiguous_heights(synthetic_run):
    z, vz = synthetic_run
    slabs = slab_density(z, LZ)
    with pytest.raises(ValueError, match="kymo_input"):
        analyze_series(slabs, z, vz, LZ, DT, n_last=4096)
    with pytest.raises(ValueError, match="kymo_input"):
        analyze_series(slabs, z, vz, LZ, DT, n_last=4096, kymo_input="guess")
    with pytest.raises(ValueError, match="16384"):
        analyze_series(slabs, z, vz, LZ, DT, kymo_input="positions")


def test_long_records_go_block_by_block_and_counts_are_taken_as_they_are(monkeypatch):
    """A record of more than BLOCK_VALUES values is transformed in blocks of slabs:
    the same slab-averaged spectrum to rounding; integer counts (a compact run file)
    give bitwise the spectrum and the transient of the same counts as floats."""
    from granviz.analysis import spectra
    from granviz.paper.table2 import transient_time

    rng = np.random.default_rng(5)
    counts = rng.poisson(1.5, size=(4096, 24)).astype(np.uint8)
    f, whole = spectra.slab_spectrum(counts.astype(float), 0.3, 4096)
    _, as_int = spectra.slab_spectrum(counts, 0.3, 4096)
    np.testing.assert_array_equal(as_int, whole)
    monkeypatch.setattr(spectra, "BLOCK_VALUES", 4096 * 5)  # blocks of 5 slabs: 5 blocks
    _, blocked = spectra.slab_spectrum(counts, 0.3, 4096)
    np.testing.assert_allclose(blocked, whole, rtol=1e-13)  # the sums' order differs
    vb = np.full(4096, 0.3) + rng.normal(0, 0.01, 4096)
    assert transient_time(counts, vb) == transient_time(counts.astype(float), vb)
