"""Tests of granviz.analysis.clusters on constructed configurations."""

import math

import numpy as np
import pytest

from granviz.analysis.clusters import (
    LINK_GAP,
    cluster_labels,
    cluster_lifetime,
    collision_rate,
    density_correlation_length,
    horizontal_velocity_variance,
    internal_motion,
    largest_cluster,
    largest_cluster_fraction,
    membership_autocorrelation,
    overlap_depths,
    overlap_histogram,
    uniformity_index,
)

BOX = (6.0, 2.0, 80.0)


def xz(points):
    """(N, 3) centres from (x, z) pairs, y = 0."""
    p = np.asarray(points, dtype=float)
    return np.column_stack([p[:, 0], np.zeros(len(p)), p[:, 1]])


def chain(z0, n, spacing=2.1, x=3.0):
    return xz([(x, z0 + k * spacing) for k in range(n)])


def test_chain_across_the_periodic_z_boundary_is_one_cluster():
    # 76.9, 79.0, 1.1 (= 81.1 wrapped), 3.2: gaps 0.1 each, across z = 80
    pos = xz([(3.0, 76.9), (3.0, 79.0), (3.0, 1.1), (3.0, 3.2), (3.0, 40.0)])
    lab = cluster_labels(pos, BOX)
    assert lab.tolist() == [0, 0, 0, 0, 1]
    assert largest_cluster_fraction(pos, BOX) == pytest.approx(4 / 5)


def test_link_across_the_periodic_x_boundary():
    # x = 0.1 and x = 4.0 are 2.1 apart through the x boundary (gap 0.1)
    pos = xz([(0.1, 10.0), (4.0, 10.0), (3.0, 50.0)])
    assert cluster_labels(pos, BOX).tolist() == [0, 0, 1]


def test_link_gap_threshold_is_strict():
    just_in = xz([(3.0, 10.0), (3.0, 10.0 + 2.0 + LINK_GAP - 1e-9)])
    just_out = xz([(3.0, 10.0), (3.0, 10.0 + 2.0 + LINK_GAP + 1e-9)])
    assert largest_cluster_fraction(just_in, BOX) == 1.0
    assert largest_cluster_fraction(just_out, BOX) == 0.5
    # a wider gap links them
    assert largest_cluster_fraction(just_out, BOX, gap=0.5) == 1.0


def test_labels_are_ordered_by_size_and_frames_are_independent():
    a = np.vstack([chain(10.0, 2), chain(40.0, 3), xz([(3.0, 70.0)])])
    b = np.vstack([chain(10.0, 5), xz([(3.0, 60.0)])])
    lab = cluster_labels(np.stack([a, b]), BOX)
    assert lab[0].tolist() == [1, 1, 0, 0, 0, 2]
    assert lab[1].tolist() == [0, 0, 0, 0, 0, 1]
    frac = largest_cluster_fraction(np.stack([a, b]), BOX)
    np.testing.assert_allclose(frac, [3 / 6, 5 / 6])


def test_isolated_spheres_give_one_over_n():
    pos = xz([(3.0, 8.0 * k) for k in range(10)])
    assert largest_cluster_fraction(pos, BOX) == pytest.approx(0.1)


def test_branching_cluster_in_two_dimensions():
    # a T shape: links along x and along z both count
    pos = xz([(1.0, 10.0), (3.1, 10.0), (5.2, 10.0), (3.1, 12.1), (3.1, 14.2)])
    assert largest_cluster(pos, BOX).all()


@pytest.mark.parametrize("bad, match", [
    (np.zeros((4, 2)), "positions must have shape"),
    (np.full((3, 3), np.nan), "NaN"),
])
def test_bad_positions(bad, match):
    with pytest.raises(ValueError, match=match):
        cluster_labels(bad, BOX)


def test_bad_box_and_gap():
    pos = chain(10.0, 3)
    with pytest.raises(ValueError, match="box must be three positive"):
        cluster_labels(pos, (6.0, 80.0))
    with pytest.raises(ValueError, match="gap must be"):
        cluster_labels(pos, BOX, gap=-0.1)
    with pytest.raises(ValueError, match="narrower than"):
        cluster_labels(pos, (4.0, 2.0, 80.0))


def test_rigid_moving_cluster_has_zero_internal_motion():
    pos = np.vstack([chain(10.0, 6), xz([(3.0, 50.0)])])
    vel = np.tile([0.13, 0.0, -0.4], (7, 1))
    vel[-1] = [0.5, 0.0, -2.0]  # a fast sphere outside the cluster does not count
    assert internal_motion(pos, vel, BOX, v_bar=0.3) == pytest.approx(0.0, abs=1e-15)


def test_internal_motion_of_a_known_velocity_field():
    # members: v - <v> = (+-0.1, +-0.2) alternately -> rms |dv| = sqrt(0.01 + 0.04)
    pos = np.vstack([chain(10.0, 4), xz([(3.0, 60.0)])])
    sign = np.array([1.0, -1.0, 1.0, -1.0])
    vel = np.zeros((5, 3))
    vel[:4, 0] = 0.05 + 0.1 * sign
    vel[:4, 2] = -0.3 + 0.2 * sign
    vel[4, 2] = -0.8
    got = internal_motion(pos, vel, BOX, v_bar=0.25)
    assert got == pytest.approx(math.sqrt(0.05) / 0.25, rel=1e-12)
    # default V-bar: -<v_z> over all five spheres = (4 * 0.3 + 0.8) / 5 = 0.4
    assert internal_motion(pos, vel, BOX) == pytest.approx(math.sqrt(0.05) / 0.4, rel=1e-12)


def test_internal_motion_per_frame_and_bad_input():
    pos = np.stack([chain(10.0, 3)] * 2)
    vel = np.zeros((2, 3, 3))
    vel[:, :, 2] = -0.5
    vel[1, 0, 0] = 0.3  # frame 1: one member moves sideways
    got = internal_motion(pos, vel, BOX)
    # dv_x = (0.2, -0.1, -0.1): rms sqrt(0.06 / 3)
    np.testing.assert_allclose(got, [0.0, math.sqrt(0.02) / 0.5], atol=1e-15)
    apart = xz([(3.0, 10.0), (3.0, 30.0)])
    assert math.isnan(internal_motion(apart, np.zeros((2, 3)) - [0, 0, 0.5], BOX))
    with pytest.raises(ValueError, match="velocities must have the shape"):
        internal_motion(pos, vel[:, :2], BOX)
    with pytest.raises(ValueError, match="v_bar must be positive"):
        internal_motion(pos, vel, BOX, v_bar=0.0)


def _labels(frames):
    return cluster_labels(np.stack(frames), BOX)


def test_frozen_cluster_lives_longer_than_the_record():
    frames = [np.vstack([chain(10.0 - 0.3 * t, 5), xz([(3.0, 60.0 - t)])]) for t in range(20)]
    res = cluster_lifetime(_labels(frames), dt_frame=15.0)
    assert res["lifetime"] == math.inf
    assert res["lower_bound"] == pytest.approx(10 * 15.0)
    np.testing.assert_allclose(res["A"], 1.0)


def test_cluster_that_dissolves_at_a_known_frame():
    # 6 spheres together for frames 0-9, then all apart: A(L) = (10 - L)/10 for
    # L < 10 (the pairs of frame t stay together only while t + L < 10), from
    # the frames t = 0..9 whose largest cluster has pairs
    together = chain(10.0, 6)
    apart = xz([(3.0, 10.0 * k) for k in range(6)])
    lab = _labels([together] * 10 + [apart] * 10)
    a = membership_autocorrelation(lab, max_lag=12)
    expected = [(10 - L) / 10 for L in range(10)] + [0.0] * 3
    np.testing.assert_allclose(a, expected, atol=1e-12)
    res = cluster_lifetime(lab, dt_frame=2.0, max_lag=12)
    # A falls below 1/e between L = 6 (0.4) and L = 7 (0.3)
    lag = 6 + (0.4 - math.exp(-1)) / 0.1
    assert res["lifetime"] == pytest.approx(2.0 * lag, rel=1e-12)


def test_lifetime_follows_the_pairs_not_the_label():
    # the largest cluster swaps identity with another one of equal members... the
    # pairs of cluster A stay together although A is no longer the largest
    a = chain(10.0, 4)
    b_small = chain(40.0, 3)
    b_big = chain(40.0, 6)
    f0 = np.vstack([a, b_small, xz([(3.0, 70.0), (3.0, 76.0), (3.0, 64.0)])])
    f1 = np.vstack([a, b_big])
    lab = _labels([f0, f1])
    assert membership_autocorrelation(lab, 1)[1] == pytest.approx(1.0)


def test_lifetime_bad_input():
    with pytest.raises(ValueError, match="dt_frame"):
        cluster_lifetime(np.zeros((3, 2), int), dt_frame=0.0)
    with pytest.raises(ValueError, match="labels must have shape"):
        membership_autocorrelation(np.zeros(3, int))
    with pytest.raises(ValueError, match="max_lag"):
        membership_autocorrelation(np.zeros((3, 2), int), max_lag=3)


def test_horizontal_velocity_variance_of_a_constructed_field():
    vel = np.zeros((2, 4, 3))
    vel[0, :, 0] = [0.1, -0.1, 0.3, -0.3]       # variance (0.01 + 0.09) / 2
    vel[1, :, 0] = 0.7 + np.array([0.2, -0.2, 0.0, 0.0])  # the drift 0.7 is removed
    vel[:, :, 2] = -5.0  # vertical motion does not count
    np.testing.assert_allclose(horizontal_velocity_variance(vel), [0.05, 0.02], rtol=1e-12)


def test_collision_rate_from_a_cumulative_count():
    t = np.arange(0, 101) * 0.3
    c = 7 * np.arange(101)  # 7 events per 0.3 a/U0
    assert collision_rate(c, t, 30) == pytest.approx(7 / 0.3 / 30)
    c2 = np.where(t < 15.0, 0, c - c[50])  # nothing before t = 15
    assert collision_rate(c2, t, 30, t_start=15.0) == pytest.approx(7 / 0.3 / 30)
    with pytest.raises(ValueError, match="non-decreasing"):
        collision_rate(c[::-1], t, 30)
    with pytest.raises(ValueError, match="n_spheres"):
        collision_rate(c, t, 0)
    with pytest.raises(ValueError, match="fewer than 2 samples"):
        collision_rate(c, t, 30, t_start=31.0)


def test_overlap_depths_and_histogram():
    # 0.05 deep in z across the boundary, 0.5 deep in x, one wall overlap of 0.25
    pos = xz([(3.0, 79.5), (3.0, 1.45), (1.0, 40.0), (2.5, 40.0)])
    wall = np.array([[0.0, 0.0, 60.0]])
    d = np.sort(overlap_depths(np.vstack([pos, xz([(1.75, 60.0)])]), BOX, wall))
    np.testing.assert_allclose(d, [0.05, 0.25, 0.5], atol=1e-12)
    h = overlap_histogram(d)
    assert h["max"] == pytest.approx(0.5) and h["n"] == 3 and sum(h["counts"]) == 3
    assert overlap_histogram([])["max"] == 0.0
    assert overlap_depths(chain(10.0, 4), BOX).size == 0
    with pytest.raises(ValueError, match="depths"):
        overlap_histogram([-1.0])


def test_density_correlation_length_of_a_top_hat():
    # a top-hat of width w along z, moving: C(s) is a triangle, half at s = w/2
    n_bins, w = 80, 16
    kymo = np.zeros((10, n_bins))
    for t in range(10):
        kymo[t, (np.arange(w) + 3 * t) % n_bins] = 1.0
    got = density_correlation_length(kymo, 1.0)
    # triangle of the mean-removed top hat: C(s)/C(0) = 1 - s n/(w (n - w)), zero at
    # s0 = w (n - w) / n, so its integral is s0 / 2
    assert got == pytest.approx(w * (n_bins - w) / (2 * n_bins), rel=1e-9)
    wide = np.zeros((10, n_bins))
    wide[:, :32] = 1.0
    assert density_correlation_length(wide, 1.0) > got
    assert math.isnan(density_correlation_length(np.ones((3, n_bins)), 1.0))
    # a sharp peak on a broad hump: the integral sees the hump's tail
    z = np.arange(n_bins)
    sharp = (z == 40).astype(float)[None, :]
    hump = sharp + 0.15 * np.exp(-0.5 * ((z - 40) / 8.0) ** 2)[None, :]
    assert density_correlation_length(hump, 1.0) > 3 * density_correlation_length(sharp, 1.0)


def test_uniformity_index_of_independent_uniform_centres_is_one():
    rng = np.random.default_rng(1)
    n, m, t = 30, 20, 4000
    counts = np.stack([np.bincount(rng.integers(0, m, n), minlength=m) for _ in range(t)])
    # binomial expectation is 1; 4000 samples: standard error about 0.005
    assert uniformity_index(counts, n) == pytest.approx(1.0, abs=0.03)
    clustered = np.zeros((5, m))
    clustered[:, 3] = n
    # all in one slab: variance n^2 (m - 1)/m^2 over the binomial n (m - 1)/m^2 = n
    assert uniformity_index(clustered, n) == pytest.approx(n, rel=1e-12)
    with pytest.raises(ValueError, match="at least 2 slabs"):
        uniformity_index(np.ones((3, 1)), n)


def test_pattern_persistence_of_a_rigid_and_of_a_changing_pattern():
    from granviz.analysis.clusters import pattern_persistence

    n_bins, t_n = 80, 400
    z = np.arange(n_bins) + 0.5
    rigid = np.stack([np.exp(-0.5 * ((z - (60.0 - 0.2 * t) % 80) / 3.0) ** 2)
                      for t in range(t_n)])
    # a moving bump keeps its shape: the co-moving correlation stays near 1
    assert pattern_persistence(rigid, 1.0, 0.3) == math.inf
    rng = np.random.default_rng(0)
    noise = rng.random((t_n, n_bins))
    # fresh noise every row: changed after one row (0.3 a/U0) or less
    assert pattern_persistence(noise, 1.0, 0.3) <= 0.3
    # a bump that fades out and back in with period 60 rows: the correlation of rows
    # half a period apart is low, so persistence is below 30 rows
    amp = np.cos(2 * np.pi * np.arange(t_n) / 60.0)[:, None]
    fading = amp * rigid + 0.01 * rng.random((t_n, n_bins))
    assert pattern_persistence(fading, 1.0, 0.3) < 30 * 0.3
    with pytest.raises(ValueError, match="at least 3 rows"):
        pattern_persistence(rigid[:2], 1.0, 0.3)
