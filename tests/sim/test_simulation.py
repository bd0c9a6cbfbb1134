"""The Simulation object: placement, determinism, limits, checkpoints."""

import math
import time

import numpy as np
import pytest

from sim import SimParams, Simulation
from sim.integrate import relax_exact, relax_factors


def test_placement_is_non_overlapping_and_seeded():
    a = Simulation(SimParams(hydro="none", seed=7))
    b = Simulation(SimParams(hydro="none", seed=7))
    c = Simulation(SimParams(hydro="none", seed=8))
    assert np.array_equal(a.positions, b.positions)
    assert not np.array_equal(a.positions, c.positions)
    assert a.min_gap() >= 0.0
    assert np.all(a.positions[:, 1] == 0.0)
    assert np.all((a.positions >= 0) & (a.positions < a.box))


def test_impossible_placement_fails_fast():
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="cannot place n = 200"):
        Simulation(SimParams(n=200, hydro="none"))
    # area fraction 1.31 > hexagonal packing: refused before any attempt
    assert time.perf_counter() - t0 < 1.0
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="random addition"):
        Simulation(SimParams(n=130, hydro="none"))  # 0.85: possible, not by RSA
    assert time.perf_counter() - t0 < 2.0


def test_given_positions_are_wrapped_and_checked():
    pos = np.array([[7.0, 0.0, -1.0], [3.0, 0.0, 40.0]])
    s = Simulation(SimParams(n=2, hydro="none"), positions=pos)
    np.testing.assert_allclose(s.positions, [[1.0, 0.0, 79.0], [3.0, 0.0, 40.0]])
    with pytest.raises(ValueError, match="spheres 0 and 1"):
        Simulation(SimParams(n=2, hydro="none"),
                   positions=np.array([[1.0, 0, 1.0], [2.5, 0, 1.0]]))
    with pytest.raises(ValueError, match="spheres 0 and 1"):  # through the periodic boundary
        Simulation(SimParams(n=2, hydro="none"),
                   positions=np.array([[0.2, 0, 1.0], [5.6, 0, 1.0]]))
    with pytest.raises(ValueError, match="shape"):
        Simulation(SimParams(n=3, hydro="none"), positions=pos)
    with pytest.raises(ValueError, match="y = 0"):
        Simulation(SimParams(n=2, hydro="none"), positions=pos + [0, 1, 0])


def test_free_draining_falls_at_unit_speed():
    s = Simulation(SimParams(hydro="none", st=0.0))
    np.testing.assert_array_equal(s.terminal_velocities(), np.tile([0.0, 0.0, -1.0], (30, 1)))
    z0 = s.positions[:, 2]
    s.run(2.0)
    dz = (s.positions[:, 2] - z0 + 40.0) % 80.0 - 40.0
    np.testing.assert_allclose(dz, -2.0, atol=1e-12)


def test_identical_parameters_give_bitwise_identical_trajectories():
    p = SimParams(hydro="rpy", st=10.0, seed=3)
    a = Simulation(p).run(30.0)
    b = Simulation(p).run(30.0)
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.velocities, b.velocities)
    assert a.n_collisions == b.n_collisions > 0


def test_checkpoint_continues_bitwise():
    p = SimParams(hydro="rpy", st=1.0, seed=5, hydro_every=3)
    ref = Simulation(p).run(20.0)
    half = Simulation(p).run(10.0)
    cont = Simulation.from_state(p, half.get_state()).run(20.0)
    assert np.array_equal(ref.positions, cont.positions)
    assert np.array_equal(ref.velocities, cont.velocities)
    assert ref.n_collisions == cont.n_collisions


def test_exact_update_composes_and_limits():
    rng = np.random.default_rng(0)
    x0, v0, vt = rng.normal(size=(3, 10))
    for st in (0.01, 1.0, 100.0):
        x1, v1 = x0.copy(), v0.copy()
        relax_exact(x1, v1, vt, 0.3, st)
        x2, v2 = x0.copy(), v0.copy()
        relax_exact(x2, v2, vt, 0.1, st)
        relax_exact(x2, v2, vt, 0.2, st)
        np.testing.assert_allclose(x2, x1, rtol=0, atol=1e-14)
        np.testing.assert_allclose(v2, v1, rtol=0, atol=1e-14)
    assert relax_factors(0.3, 0.0) == (0.0, 0.0)
    assert relax_factors(0.3, math.inf) == (0.3, 1.0)
    # stable for dt >> St': the velocity is v_t to round-off, never blows up
    x, v = x0.copy(), v0.copy()
    relax_exact(x, v, vt, 1e3, 1e-3)
    np.testing.assert_allclose(v, vt, atol=1e-15)


def test_small_st_approaches_the_kinematic_limit():
    kw = dict(hydro="rpy", seed=1, dt=0.05)
    ref = Simulation(SimParams(st=0.0, **kw)).run(5.0)
    errs = []
    for st in (1e-1, 1e-2, 1e-3):
        s = Simulation(SimParams(st=st, **kw)).run(5.0)
        d = (s.positions - ref.positions + 40.0) % 80.0 - 40.0
        errs.append(np.max(np.abs(d)))
    # the lag behind v_t is ~ St' |dv_t/dt|: errors fall roughly like St'
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-2


def test_st_changes_between_steps_without_restart():
    s = Simulation(SimParams(hydro="rpy", st=10.0, seed=2)).run(2.0)
    s.st = 0.0
    s.step(1)
    np.testing.assert_allclose(s.velocities, s.terminal_velocities(), atol=0.05)
    s.st = math.inf
    v, n0 = s.velocities, s.n_collisions
    s.step(1)
    # ballistic from here: only this step's collisions may change velocities,
    # and elastic collisions of equal masses keep the total momentum
    if s.n_collisions == n0:
        assert np.array_equal(s.velocities, v)
    else:
        assert not np.array_equal(s.velocities, v)
    np.testing.assert_allclose(s.velocities.sum(axis=0), v.sum(axis=0), rtol=0, atol=1e-12)
    assert s.params.st == 10.0 and s.st == math.inf


def test_ballistic_run_starts_at_terminal_velocities():
    p = SimParams.preset("e", hydro="rpy")
    s = Simulation(p)
    np.testing.assert_allclose(s.velocities, s.terminal_velocities(), atol=1e-15)
