"""Tests of granviz.analysis.density: slab densities, kymographs, V-bar and V_c."""

import math

import numpy as np
import pytest
from scipy import integrate

from granviz.analysis.density import (cap_fraction_below, cluster_speed, cluster_speed_detail,
                                      dominant_mode, kymograph, mean_settling_speed,
                                      slab_density)

LZ = 80.0
DT = 0.3


@pytest.fixture
def moving_cluster():
    """Factory: heights (T, N) of a Gaussian cluster moving at ``v_down``
    through a background of faster spheres, with thermal jitter."""

    def make(v_down, n_frames=4000, n_cluster=20, n_background=10, seed=0):
        rng = np.random.default_rng(seed)
        t = np.arange(n_frames) * DT
        z0 = 30.0 + rng.normal(0.0, 3.0, n_cluster)
        cluster = z0[None, :] - v_down * t[:, None]
        zb = rng.uniform(0.0, LZ, n_background)
        background = zb[None, :] - 0.4 * t[:, None]
        z = np.concatenate([cluster, background], axis=1)
        return z + rng.normal(0.0, 0.3, z.shape)

    return make


# ---------------------------------------------------------------------------
# slab densities
# ---------------------------------------------------------------------------

def test_cap_fraction_known_values():
    # F(u) = (u+1)^2 (2-u)/4; F(0.5) = 1 - cap of height 0.5 = 1 - pi h^2 (3 - h)/3 / (4 pi/3)
    cap = math.pi * 0.25 * (3 - 0.5) / 3 / (4 * math.pi / 3)
    got = cap_fraction_below([-2.0, -1.0, 0.0, 0.5, 1.0, 3.0])
    np.testing.assert_allclose(got, [0.0, 0.0, 0.5, 1.0 - cap, 1.0, 1.0], rtol=0, atol=1e-15)


def test_count_rule_matches_loop_and_conserves():
    rng = np.random.default_rng(1)
    z = rng.uniform(-200.0, 200.0, size=(50, 30))
    z[0, :4] = [0.0, 4.0, 79.999999, -1e-18]  # edges and a wrap-rounding case
    dens = slab_density(z, LZ, n_slabs=20)
    assert dens.shape == (50, 20)
    np.testing.assert_array_equal(dens.sum(axis=1), 30.0)
    expected = np.zeros((50, 20))
    for t in range(50):
        for zi in z[t]:
            expected[t, min(int(math.floor((zi % LZ) / 4.0)), 19)] += 1
    np.testing.assert_array_equal(dens, expected)
    # a centre exactly on an edge belongs to the slab above it
    assert dens[0, 1] >= 1


@pytest.mark.parametrize("n_slabs", [1, 7, 20, 80, 200])
def test_volume_rule_conserves_each_sphere(n_slabs):
    rng = np.random.default_rng(2)
    z = rng.uniform(-100.0, 100.0, size=(40, 30))
    z[0, :3] = [0.0, 79.9, 0.5]  # spheres straddling the periodic boundary
    dens = slab_density(z, LZ, n_slabs=n_slabs, rule="volume")
    np.testing.assert_allclose(dens.sum(axis=1), 30.0, rtol=1e-13)
    assert dens.min() >= -1e-15


@pytest.mark.parametrize("zc", [0.3, 2.0, 5.55, 9.9])
def test_volume_rule_against_quadrature(zc):
    lz, n_slabs = 10.0, 7
    h = lz / n_slabs

    def area(z):  # cross-section of the periodic images of the unit sphere, / sphere volume
        total = 0.0
        for m in (-1, 0, 1):
            u = z - (zc + m * lz)
            if abs(u) < 1.0:
                total += math.pi * (1.0 - u * u)
        return total / (4.0 * math.pi / 3.0)

    ref = [integrate.quad(area, k * h, (k + 1) * h, points=[zc, zc - 1, zc + 1],
                          epsabs=1e-13, epsrel=1e-13)[0] for k in range(n_slabs)]
    got = slab_density([zc], lz, n_slabs=n_slabs, rule="volume")
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11)


def _volume_slabs_numpy(z, lz, n_slabs, radius):
    """The vectorised numpy form of the volume rule (one bincount per pass)."""
    zw = np.mod(z, lz)
    h = lz / n_slabs
    n_frames = zw.shape[0]
    offset = (np.arange(n_frames) * n_slabs)[:, None]
    k_lo = np.floor((zw - radius) / h).astype(np.int64)
    out = np.zeros(n_frames * n_slabs)
    f_lower = cap_fraction_below((k_lo * h - zw) / radius)
    for j in range(int(math.floor(2.0 * radius / h)) + 2):
        k = k_lo + j
        f_upper = cap_fraction_below(((k + 1) * h - zw) / radius)
        out += np.bincount((np.mod(k, n_slabs) + offset).ravel(),
                           weights=(f_upper - f_lower).ravel(), minlength=n_frames * n_slabs)
        f_lower = f_upper
    return out.reshape(n_frames, n_slabs)


@pytest.mark.parametrize("lz,n_slabs,radius", [(80.0, 80, 1.0), (80.0, 20, 1.0),
                                                (33.3, 7, 1.0), (10.0, 40, 0.7)])
def test_volume_rule_kernel_is_bitwise_the_numpy_form(lz, n_slabs, radius):
    rng = np.random.default_rng(3)
    z = rng.uniform(-5.0, 90.0, size=(300, 30))
    z[0, :3] = [0.0, lz - 1e-13, -1e-300]
    got = slab_density(z, lz, n_slabs=n_slabs, rule="volume", radius=radius)
    assert np.array_equal(got, _volume_slabs_numpy(z, lz, n_slabs, radius))


def test_slab_density_single_frame_shape_and_default_rule():
    z = np.array([1.0, 5.0, 6.0, 79.0])
    dens = slab_density(z, LZ)
    assert dens.shape == (20,)
    np.testing.assert_array_equal(dens[[0, 1, 19]], [1.0, 2.0, 1.0])


@pytest.mark.parametrize("kwargs, word", [
    (dict(z=np.zeros((2, 3, 3)), lz=LZ), "z"),
    (dict(z=[1.0, float("nan")], lz=LZ), "z"),
    (dict(z=[1.0], lz=0.0), "lz"),
    (dict(z=[1.0], lz=LZ, n_slabs=0), "n_slabs"),
    (dict(z=[1.0], lz=LZ, rule="mass"), "rule"),
])
def test_slab_density_bad_input(kwargs, word):
    with pytest.raises(ValueError, match=word):
        slab_density(**kwargs)


def test_kymograph_shape_rule_and_bad_input():
    rng = np.random.default_rng(3)
    z = rng.uniform(0, LZ, size=(10, 30))
    k = kymograph(z, LZ)
    assert k.shape == (10, 80)
    np.testing.assert_allclose(k.sum(axis=1), 30.0, rtol=1e-13)
    np.testing.assert_allclose(k, slab_density(z, LZ, n_slabs=80, rule="volume"))
    with pytest.raises(ValueError, match="z"):
        kymograph(z[0], LZ)


# ---------------------------------------------------------------------------
# speeds
# ---------------------------------------------------------------------------

def test_mean_settling_speed():
    rng = np.random.default_rng(4)
    v = rng.normal(0.0, 0.1, size=(100, 30, 3))
    v[..., 2] += -0.28
    expected = -v[..., 2].mean()
    assert mean_settling_speed(v) == pytest.approx(expected, rel=1e-14)
    assert mean_settling_speed(v[..., 2]) == pytest.approx(expected, rel=1e-14)
    assert 0.27 < expected < 0.29
    with pytest.raises(ValueError, match="v"):
        mean_settling_speed(np.zeros((5, 4, 2)))
    with pytest.raises(ValueError, match="v"):
        mean_settling_speed([[float("nan")]])


@pytest.mark.parametrize("v_down", [0.12, 0.21, -0.18])
def test_cluster_speed_of_moving_cluster(moving_cluster, v_down):
    # travels 4000 * 0.3 * |V| = 144..252 a, i.e. wraps the 80-a period 2-3 times
    z = moving_cluster(v_down)
    kymo = kymograph(z, LZ)
    got = cluster_speed(kymo, LZ / 80, DT)
    assert got == pytest.approx(v_down, rel=0.01)


def test_cluster_speed_of_analytic_pattern_and_detail():
    # two unequal periodic Gaussian bumps moving down at 0.5 (travel 600 a)
    t = np.arange(4000)[:, None] * DT
    zc = (np.arange(80) + 0.5)[None, :]
    kymo = np.zeros((4000, 80))
    for centre, height in ((10.0, 1.0), (50.0, 0.6)):
        d = (zc - (centre - 0.5 * t) + LZ / 2) % LZ - LZ / 2
        kymo += height * np.exp(-0.5 * (d / 2.5) ** 2)
    detail = cluster_speed_detail(kymo, 1.0, DT)
    assert detail["speed"] == pytest.approx(0.5, rel=0.01)
    assert len(detail["lags"]) >= 10
    assert np.all(detail["peak_corr"] > 0.9)
    # displacement grows beyond the period: it was unwrapped
    assert detail["displacement"].max() > LZ


def test_cluster_speed_of_uniform_state_is_nan():
    assert math.isnan(cluster_speed(np.full((100, 80), 0.375), 1.0, DT))


@pytest.mark.parametrize("kwargs, word", [
    (dict(kymo=np.zeros(80), dz=1.0, dt_sample=DT), "kymo"),
    (dict(kymo=np.full((10, 80), np.nan), dz=1.0, dt_sample=DT), "kymo"),
    (dict(kymo=np.zeros((10, 80)), dz=-1.0, dt_sample=DT), "dz"),
    (dict(kymo=np.zeros((10, 80)), dz=1.0, dt_sample=0.0), "dt_sample"),
    (dict(kymo=np.zeros((10, 80)), dz=1.0, dt_sample=DT, max_lag=10), "max_lag"),
])
def test_cluster_speed_bad_input(kwargs, word):
    with pytest.raises(ValueError, match=word):
        cluster_speed(**kwargs)


def _plugs(lz, centres, t, v, width=10.0, n_rows=40):
    """Kymograph rows (1 a bins) of plugs of width ``width`` a drifting down at v."""
    z = np.arange(lz) + 0.5
    rows = []
    for k in range(n_rows):
        row = np.full(lz, 0.2)
        for c in centres:
            d = (z - (c - v * t * k)) % lz
            d = np.minimum(d, lz - d)
            row += np.exp(-0.5 * (d / (width / 2)) ** 2)
        rows.append(row)
    return np.array(rows)


@pytest.mark.parametrize("lz, centres, m", [
    (320, [40.0, 147.0, 253.0], 3),  # three plugs 106-107 a apart
    (1280, [100.0 + 320.0 * i for i in range(4)], 4),
    (640, [200.0], 1),  # one plug: the period
])
def test_dominant_mode_counts_evenly_spaced_plugs(lz, centres, m):
    kymo = _plugs(lz, centres, t=3.0, v=0.1)
    got, spacing, share = dominant_mode(kymo, 1.0, 4.0)
    assert got == m
    assert spacing == pytest.approx(lz / m)
    # narrow plugs spread their power over m, 2m, 3m ...
    assert 0.0 < share < 0.5


def test_dominant_mode_of_a_sinusoid_holds_all_the_power():
    z = np.arange(200) + 0.5
    kymo = np.array([1.0 + 0.5 * np.cos(2 * np.pi * 5 * (z + 0.3 * k) / 200) for k in range(8)])
    m, spacing, share = dominant_mode(kymo, 1.0, 4.0)
    assert (m, spacing) == (5, 40.0) and share == pytest.approx(1.0)


def test_dominant_mode_of_two_close_plugs_is_their_distance():
    # two plugs 100 a apart in 400 a: |1 + exp(2 pi i m / 4)|^2 is largest at m = 4,
    # the pattern a slab sees most strongly is a plug every 100 a
    kymo = _plugs(400, [100.0, 200.0], t=1.0, v=0.1)
    m, spacing, _ = dominant_mode(kymo, 1.0, 4.0)
    assert m == 4 and spacing == 100.0


@pytest.mark.parametrize("kymo, word", [
    (np.ones(10), "n_bins"),
    (np.full((3, 40), np.nan), "non-finite"),
    (np.full((3, 40), 0.5), "no density variation"),
])
def test_dominant_mode_bad_input(kymo, word):
    with pytest.raises(ValueError, match=word):
        dominant_mode(kymo, 1.0)
