"""Deferred rests (``rest_overlap``): a slow contact that comes to rest overlaps by at most
the bound until the next projection of its cluster, which pushes it out (at most at
REST_PUSH) and holds it."""

import math

import numpy as np
import pytest

from sim import SimParams, Simulation
from sim.collisions import REST_PUSH, REST_SLOP, advance_contacts

NO_WALL = np.zeros((0, 2))


def _steps(xz, v, vt, steps, rest_overlap, dt=0.1, st=10.0, lx=6.0, lz=80.0, rest=None,
           n_rest=0):
    """Steps of the collision kernel with v_t held (overlap check every step); returns
    (events, n_rest, rest, stats, deepest overlap at any step end, repairs)."""
    if rest is None:
        rest = np.zeros((4 * len(xz) + 16, 3), np.int64)
    stats = np.zeros(3)
    events = repairs = 0
    deepest = 0.0
    for _ in range(steps):
        ev, rep, depth, n_rest = advance_contacts(xz, v, vt, NO_WALL, lx, lz, st, dt, 10_000,
                                                  True, 0.01, False, rest, n_rest, stats,
                                                  rest_overlap)
        events += ev
        repairs += rep
        deepest = max(deepest, depth)
    return events, n_rest, rest, stats, deepest, repairs


def _slow_pair(closing):
    # 1e-6 apart, the upper sphere settling ``closing`` U0 faster: it touches at
    # t = 1e-6 / closing and then presses on
    xz = np.array([[3.0, 10.0], [3.0, 12.000001]])
    vt = np.array([[0.0, -1.0], [0.0, -1.0 - closing]])
    return xz, vt.copy(), vt


def _separation_speed(v):
    """Separation speed (U0) of the pair: d/dt of its centre distance."""
    return v[1, 1] - v[0, 1]


def test_slow_rest_overlaps_within_its_bound_and_is_pushed_out_at_the_next_step():
    xz, v, vt = _slow_pair(1e-3)
    _, n_rest, rest, stats, depth, rep = _steps(xz, v, vt, 1, rest_overlap=1e-3)
    # it came to rest within the step, and no projection held it there: it
    # closed on at 1e-3 U0 for the ~0.099 a/U0 left, so overlaps by ~1e-4
    assert n_rest == 1 and stats[2] == 1 and rep == 0
    overlap = 2.0 - (xz[1, 1] - xz[0, 1])
    assert 0.9e-4 < overlap <= 1e-3 and depth == pytest.approx(overlap)
    # the next step's projection pushes it out (at 1e-4 / 0.1 < REST_PUSH)
    _, n_rest, rest, _, _, rep = _steps(xz, v, vt, 1, 1e-3, rest=rest, n_rest=n_rest)
    assert n_rest == 1 and rep == 0
    assert abs(xz[1, 1] - xz[0, 1] - 2.0) < 1e-10
    assert 0.0 < _separation_speed(v) <= REST_PUSH  # the rebound it leaves
    # the field presses it again: ever slower rebounds (each at most the last
    # approach times t_left / dt), then it stays (measured: 18 events, at rest
    # from step ~400 on)
    events, n_rest, rest, _, deepest, rep = _steps(xz, v, vt, 600, 1e-3, rest=rest,
                                                   n_rest=n_rest)
    assert n_rest == 1 and rep == 0 and events <= 25 and deepest < overlap
    assert abs(_separation_speed(v)) < 1e-12
    assert abs(xz[1, 1] - xz[0, 1] - 2.0) < 1e-10
    # and let go as soon as the field pulls the pair apart
    vt[1, 1] = -0.9
    _, n_rest, *_ = _steps(xz, v, vt, 50, 1e-3, rest=rest, n_rest=n_rest)
    assert n_rest == 0 and xz[1, 1] - xz[0, 1] - 2.0 > 1e-3


def test_deferred_overlap_is_pushed_out_no_faster_than_rest_push():
    # closing at 9e-3 U0 (its rebound would be slower than rest_speed 0.01): it
    # overlaps by ~9e-4 within the step; pushing that out in one step of 0.1
    # would take 9e-3 U0, the cap REST_PUSH holds it at 1e-3
    xz, v, vt = _slow_pair(9e-3)
    _, n_rest, rest, _, _, rep = _steps(xz, v, vt, 1, rest_overlap=1e-3)
    overlap = 2.0 - (xz[1, 1] - xz[0, 1])
    assert n_rest == 1 and rep == 0 and 8e-4 < overlap <= 1e-3
    _, n_rest, rest, _, _, rep = _steps(xz, v, vt, 1, 1e-3, rest=rest, n_rest=n_rest)
    assert n_rest == 1 and rep == 0
    assert _separation_speed(v) == pytest.approx(REST_PUSH, abs=1e-12)
    left = 2.0 - (xz[1, 1] - xz[0, 1])
    assert left == pytest.approx(overlap - REST_PUSH * 0.1, abs=1e-12)


def test_rest_whose_overlap_could_pass_the_bound_is_projected_at_once():
    # the same pair with a bound below what it would overlap by the step's end
    xz, v, vt = _slow_pair(1e-3)
    _, n_rest, _, stats, depth, rep = _steps(xz, v, vt, 1, rest_overlap=1e-5)
    assert n_rest == 1 and stats[2] == 1 and rep == 0
    assert depth <= REST_SLOP
    assert xz[1, 1] - xz[0, 1] - 2.0 > -REST_SLOP


def _pressed_packing():
    # 18 spheres in rows of 3 closed through periodic x, 0.02 apart, each row
    # settling 0.01 U0 faster than the one below (as in test_resting)
    rows = 6
    xz = np.array([[2.0 * k + (r % 2), 10.0 + (math.sqrt(3.0) + 0.02) * r]
                   for r in range(rows) for k in range(3)])
    xz[:, 0] += 0.02 * np.repeat(np.arange(rows) % 2, 3)
    vt = np.column_stack([np.zeros(len(xz)), -1.0 - 0.01 * np.repeat(np.arange(rows), 3)])
    return xz, vt.copy(), vt


@pytest.mark.parametrize("bound", [1e-4, 1e-3])
def test_pressed_packing_with_deferred_rests_keeps_every_overlap_within_the_bound(bound):
    # closed rings that open and rejoin: many rests defer, none overlaps past
    # the bound at any step end, none is repaired, no storm
    xz, v, vt = _pressed_packing()
    events, n_rest, rest, stats, depth, rep = _steps(xz, v, vt, 1000, bound)
    assert rep == 0 and stats[0] == 0
    assert REST_SLOP < depth <= bound  # deferred (deeper than the solver leaves) but bounded
    late, n_rest, rest, stats, depth, rep = _steps(xz, v, vt, 500, bound, rest=rest,
                                                   n_rest=n_rest)
    assert rep == 0 and stats[0] == 0 and depth <= bound
    # measured over steps 1000-1500: 34-36 of the 33 + 12 possible contacts
    # rest (41-47 with every rest projected at once), and the rebounds that the
    # push-out leaves (at most REST_PUSH) keep the rows' velocities 3e-4 to
    # 1e-3 U0 apart (4e-5 to 8e-5 at once)
    assert n_rest >= 25
    assert np.ptp(v[:, 1]) < 2.0 * REST_PUSH
    xz0, v0, vt0 = _pressed_packing()
    _, n0, r0, *_ = _steps(xz0, v0, vt0, 1000, 0.0)
    late0, *_ = _steps(xz0, v0, vt0, 500, 0.0, rest=r0, n_rest=n0)
    # fewer contact events with the rests deferred (measured 2300-2340 a 500
    # steps, against 3460 at once)
    assert late < late0 < 5000


def test_simulation_defers_within_the_bound_and_off_is_the_rule_before():
    p = SimParams(st=10.0, n=45, hydro="rpy", seed=1, dt=0.3)
    assert p.rest_overlap == 1e-3  # the default
    s = Simulation(p)
    s.run(900.0)
    assert s.n_repairs == 0 and REST_SLOP < s.max_overlap <= p.rest_overlap
    off = Simulation(p.replace(rest_overlap=0.0))
    off.run(900.0)
    assert off.n_repairs == 0 and off.max_overlap <= REST_SLOP


@pytest.mark.parametrize("bad", [-1e-6, 0.01, 0.5, math.nan, math.inf, "x"])
def test_bad_rest_overlap_is_one_line(bad):
    with pytest.raises(ValueError, match="rest_overlap") as exc:
        SimParams(rest_overlap=bad)
    assert "\n" not in str(exc.value)


def test_parameters_stored_before_deferred_rests_load_with_them_off():
    d = SimParams().to_dict()
    del d["rest_overlap"]
    assert SimParams.from_dict(d).rest_overlap == 0.0
    assert SimParams.from_dict(SimParams().to_dict()).rest_overlap == 1e-3
