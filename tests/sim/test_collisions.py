"""Event-driven elastic collisions (elastic hard cores, the README's "The model")."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from sim import SimParams, Simulation
from sim.collisions import advance, contact_time


def _with_velocities(params, v, positions=None):
    s = Simulation(params, positions=positions)
    st = s.get_state()
    st["v"] = np.asarray(v, dtype=float)
    return Simulation.from_state(params, st)


def test_ballistic_gas_conserves_energy_and_momentum_over_1e4_collisions():
    p = SimParams(hydro="none", st=math.inf, n=30, dt=0.1, seed=4)
    rng = np.random.default_rng(11)
    s = _with_velocities(p, rng.normal(size=(30, 2)))
    s.check_overlaps = True
    ke0 = 0.5 * np.sum(s.velocities ** 2)
    p0 = s.velocities.sum(axis=0)
    worst_gap = np.inf
    while s.n_collisions < 10_000:
        s.step(50)
        worst_gap = min(worst_gap, s.min_gap())
    ke = 0.5 * np.sum(s.velocities ** 2)
    # elastic exchange of normal components: exact up to round-off
    assert abs(ke / ke0 - 1.0) < 1e-11
    assert np.max(np.abs(s.velocities.sum(axis=0) - p0)) < 1e-11
    assert worst_gap > -1e-9
    assert s.n_repairs == 0


def test_head_on_pair_exchanges_velocities_at_contact():
    p = SimParams(hydro="none", st=math.inf, n=2, box=(6.0, 2.0, 40.0), dt=1.0)
    pos = np.array([[3.0, 0.0, 10.0], [3.0, 0.0, 15.0]])
    s = _with_velocities(p, [[0.0, 1.0], [0.0, -0.5]], positions=pos)
    s.step(1)  # contact after (5 - 2) / 1.5 = 2 time units: not yet
    assert s.n_collisions == 0
    s.step(2)
    assert s.n_collisions == 1
    np.testing.assert_allclose(s.velocities[:, 2], [-0.5, 1.0], atol=1e-15)
    # contact at t = 2 at z = 12 and 14; then 1 time unit apart
    np.testing.assert_allclose(s.positions[:, 2], [12.0 - 0.5, 14.0 + 1.0], atol=1e-12)


def test_contact_time_on_relaxation_trajectory_matches_root():
    st = 0.7
    d0, w, wt = 3.0, -2.5, 0.4  # approaching, but relaxing towards separation
    def gap(t):
        g = st * (1.0 - math.exp(-t / st))
        return d0 + wt * t + (w - wt) * g - 2.0
    t_ref = brentq(gap, 0.0, 1.0, xtol=1e-15)
    t = contact_time(0.0, d0, 0.0, w, 0.0, wt, st, 5.0, False)
    assert abs(t - t_ref) < 1e-10
    # oblique approach that misses: no contact
    assert contact_time(2.5, 0.0, 0.0, 1.0, 0.0, 1.0, st, 5.0, False) < 0
    # relaxation turns it round before contact: no contact
    assert contact_time(0.0, 3.0, 0.0, -1.0, 0.0, 1.0, 0.1, 5.0, False) < 0


def test_no_pair_passes_through_another_with_a_huge_step():
    # a step 100x longer than the crossing time: the sweep still stops them
    p = SimParams(hydro="none", st=math.inf, n=2, box=(6.0, 2.0, 40.0), dt=100.0)
    pos = np.array([[3.0, 0.0, 10.0], [3.0, 0.0, 14.0]])
    s = _with_velocities(p, [[0.0, 1.0], [0.0, -1.0]], positions=pos)
    s.step(1)
    assert s.n_collisions >= 1
    assert s.min_gap() > -1e-9


def test_wall_reflects_elastically():
    p = SimParams(hydro="none", st=math.inf, n=1, box=(6.0, 2.0, 20.0), dt=3.0, wall=True)
    s = _with_velocities(p, [[-1.0, 0.0]], positions=np.array([[4.0, 0.0, 5.0]]))
    wz = s.wall_positions[:, 2]
    assert len(wz) == 10 and np.allclose(np.diff(wz), 2.0)
    s.step(1)
    assert s.n_collisions == 1
    assert s.min_gap() > -1e-9
    assert abs(np.linalg.norm(s.velocities[0]) - 1.0) < 1e-12  # speed kept


def test_kinematic_contact_removes_approach_only():
    # St' = 0: a sphere falling at -e_z onto a slower one below (set via
    # the contact rule directly on the kernel)
    xz = np.array([[3.0, 10.0], [3.0, 12.5]])
    v = np.zeros((2, 2))
    vt = np.array([[0.0, -0.2], [0.0, -1.0]])
    ev, rep, depth = advance(xz, v, vt, np.zeros((0, 2)), 6.0, 40.0, 0.0, 2.0, 1000, True)
    assert ev == 1 and rep == 0 and depth < 1e-12
    np.testing.assert_allclose(v[:, 1], [-0.6, -0.6], atol=1e-14)  # mean normal velocity
    assert abs(np.hypot(*(xz[1] - xz[0])) - 2.0) < 1e-9


def test_no_overlap_in_a_dense_ballistic_gas():
    p = SimParams(hydro="none", st=math.inf, n=60, dt=0.2, seed=2)
    rng = np.random.default_rng(5)
    s = _with_velocities(p, 3.0 * rng.normal(size=(60, 2)))
    s.check_overlaps = True
    for _ in range(40):
        s.step(10)
        assert s.min_gap() > -1e-9
    assert s.n_collisions > 1000 and s.n_repairs == 0


def test_unchecked_steps_equal_checked_steps_bitwise():
    # the end-of-step overlap check runs only when the contact search says
    # it may find something; when it finds nothing, skipping it changes
    # nothing: the same trajectory with the check after every step
    p = SimParams(hydro="rpy", st=10.0, seed=6)
    a = Simulation(p)
    b = Simulation(p)
    b.check_overlaps = True
    a.run(60.0)
    b.run(60.0)
    assert a.n_collisions == b.n_collisions > 0 and b.n_repairs == 0
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.velocities, b.velocities)


def _random_configuration(rng, n, box, wall):
    from sim.placement import random_placement, wall_positions
    w = wall_positions(box) if wall else np.zeros((0, 2))
    xz = random_placement(n, box, int(rng.integers(1 << 30)), wall=w)
    # a pair straddling the periodic z boundary, 0.6 apart
    trial = xz.copy()
    x0 = rng.uniform(2.5, 5.5)
    trial[0], trial[1] = (x0, box[2] - 1.3), (x0 + rng.uniform(-0.5, 0.5), 1.3)
    from sim.placement import find_overlap
    if find_overlap(np.vstack([trial, w]), box[0], box[2]) is None:
        xz = trial
    return xz, w


@pytest.mark.parametrize("wall", [False, True])
def test_cell_list_sweep_finds_the_events_of_the_all_pairs_sweep(wall):
    from sim.collisions import earliest_event
    rng = np.random.default_rng(12)
    box = (6.0, 2.0, 80.0)
    found = 0
    across = 0
    for _ in range(60):
        xz, w = _random_configuration(rng, int(rng.integers(5, 40)), box, wall)
        n = len(xz)
        v = rng.normal(scale=float(rng.choice([0.3, 1.0, 3.0])), size=(n, 2))
        vt = rng.normal(scale=0.3, size=(n, 2)) + [0.0, -1.0]
        v[0, 1], v[1, 1] = 2.5, -2.5  # the straddling pair approaches
        for st, t_max in ((10.0, 0.3), (math.inf, 0.5), (0.0, 0.3), (0.5, 0.3)):
            a = earliest_event(xz, v, vt, w, box[0], box[2], st, t_max, cells=True)
            b = earliest_event(xz, v, vt, w, box[0], box[2], st, t_max, cells=False)
            assert a == b  # same time, pair and flag: bitwise
            found += a[1] >= 0
            if a[1] >= 0 and a[2] >= 0:
                across += abs(xz[a[1], 1] - xz[a[2], 1]) > 0.5 * box[2]
    # the configurations do collide, and some events cross the z boundary
    assert found > 100 and across > 0


def test_cell_list_contact_projection_equals_all_pairs():
    from sim.collisions import project_contacts, touching_pairs
    box = (6.0, 2.0, 80.0)
    # touching pairs along z through the periodic boundary, across the x
    # boundary, and on the wall column at x = 0 (wall spheres at z = 1, 3, ...)
    xz = np.array([[3.0, 79.5], [3.0, 1.5], [5.5, 20.0], [1.5, 20.0], [2.0, 5.0],
                   [3.0, 40.0], [3.0 + math.sqrt(3.0), 41.0]])
    from sim.placement import wall_positions
    w = wall_positions(box)
    xz[4] = [2.0, w[2, 1]]  # touches wall sphere 2
    rng = np.random.default_rng(1)
    for cells in (True, False):
        m, pi, pj, *_ = touching_pairs(xz, w, box[0], box[2], cells)
        pairs = sorted(zip(pi[:m].tolist(), pj[:m].tolist()))
        if cells:
            ref = pairs
    assert pairs == ref and (0, 1) in ref and (2, 3) in ref and (4, -4) in ref and (5, 6) in ref
    v = rng.normal(size=(7, 2))
    va, vb = v.copy(), v.copy()
    sa = project_contacts(xz, va, w, box[0], box[2], 500, True)
    sb = project_contacts(xz, vb, w, box[0], box[2], 500, False)
    assert sa == sb and np.array_equal(va, vb)


@pytest.mark.parametrize("wall", [False, True])
def test_cell_list_repair_is_the_all_pairs_repair_bitwise(wall):
    # overlapping configurations: shallow overlaps everywhere (resting pairs
    # marked, so the REST_SLOP rule is met too), across the periodic z
    # boundary, and deep ones that push spheres past REPAIR_MOVE, after which
    # the scan goes on over all pairs
    from sim.collisions import REPAIR_MOVE, REST_MARKS, _repair
    rng = np.random.default_rng(4)
    box = (6.0, 2.0, 80.0)
    deep = 0
    for trial in range(40):
        xz, w = _random_configuration(rng, int(rng.integers(10, 40)), box, wall)
        n = len(xz)
        xz = xz + rng.normal(scale=float(rng.choice([1e-9, 1e-3, 0.3])), size=xz.shape)
        if trial % 4 == 0:  # a pile: spheres dropped onto each other
            xz[: n // 2, 1] = rng.uniform(box[2] - 3.0, box[2] + 3.0, n // 2)
        rmark = np.full((n, REST_MARKS), -1, np.int64)
        rcount = np.zeros(n, np.int64)
        for i in range(0, n - 1, 2):
            rmark[i, 0], rcount[i] = i + 1, 1
        a, b = xz.copy(), xz.copy()
        ra = _repair(a, w, box[0], box[2], rmark, rcount, True)
        rb = _repair(b, w, box[0], box[2], rmark, rcount, False)
        assert ra == rb and np.array_equal(a, b)
        deep += np.abs(a - xz).max() > REPAIR_MOVE
    assert deep > 3  # the switch to all pairs was taken


def test_cell_list_repair_of_a_long_pipe_pushes_as_all_pairs_do():
    # N = 3840 in 6 x 2 x 10240 with a few overlaps: the same pushes as all pairs
    from sim.collisions import _repair
    from sim.placement import random_placement
    n, lz = 3840, 10240.0
    xz = random_placement(n, (6.0, 2.0, lz), 0, wall=np.zeros((0, 2)))
    xz[1] = xz[0] + [1.9, 0.3]  # overlaps sphere 0 (and maybe others)
    rmark, rcount = np.empty((n, 1), np.int64), np.zeros(n, np.int64)
    a, b = xz.copy(), xz.copy()
    ra = _repair(a, np.zeros((0, 2)), 6.0, lz, rmark, rcount, True)
    rb = _repair(b, np.zeros((0, 2)), 6.0, lz, rmark, rcount, False)
    assert ra == rb and ra[0] >= 1 and np.array_equal(a, b)


def test_cell_list_sweep_is_linear_in_n_for_a_long_pipe():
    # what the cell list is for: 6 x 2 x 10240 with N = 3840 has far fewer
    # candidate pairs than N^2 / 2 (count, not timing: see granviz bench collisions)
    from sim.cell import n_z_cells, z_cells, z_neighbours
    p = SimParams(n=3840, box=(6.0, 2.0, 10240.0), hydro="none", seed=0)
    from sim.placement import random_placement
    xz = random_placement(p.n, p.box, 0, wall=np.zeros((0, 2)))
    nc = n_z_cells(p.box[2], 2.0 + 2.0 * 1.0 * 0.3, 2 * p.n + 8)
    cell, start, order = z_cells(xz, p.box[2], nc)
    buf = np.empty(p.n, np.int64)
    pairs = sum(z_neighbours(cell[i], nc, start, order, i, buf) for i in range(p.n))
    assert nc > 1000 and pairs < 10 * p.n
