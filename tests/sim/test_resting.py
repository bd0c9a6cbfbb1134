"""Resting contacts, the wet restitution rule and the event-cap count at St' > 0."""

import math

import numpy as np
import pytest

from sim import SimParams, Simulation
from sim.collisions import REST_GAP, REST_SLOP, WET_STOKES, advance_contacts, restitution

NO_WALL = np.zeros((0, 2))
#: the resting threshold of these tests, U0
REST = 0.01


def _run(xz, v, vt, st, steps, dt=0.1, lx=6.0, lz=80.0, rest_speed=0.01, wet=False,
         wall=NO_WALL, max_events=10_000, rest=None, n_rest=0, repairs_ok=False):
    """Steps of the collision kernel with v_t held; returns events, rests and stats."""
    if rest is None:
        rest = np.zeros((4 * len(xz) + 16, 3), np.int64)
    stats = np.zeros(3)
    events = 0
    worst = np.inf
    for _ in range(steps):
        ev, rep, depth, n_rest = advance_contacts(xz, v, vt, wall, lx, lz, st, dt, max_events,
                                                  True, rest_speed, wet, rest, n_rest, stats)
        assert rep == 0 or repairs_ok
        worst = min(worst, -depth)
        events += ev
    return events, n_rest, rest, stats, worst


def _pressed_pair():
    # the upper sphere settles faster than the lower one: the field presses them
    xz = np.array([[3.0, 10.0], [3.0, 12.5]])
    v = np.array([[0.0, -0.8], [0.0, -1.0]])
    vt = np.array([[0.0, -0.8], [0.0, -1.0]])
    return xz, v, vt


def test_pressed_pair_comes_to_rest_within_a_few_events():
    xz, v, vt = _pressed_pair()
    events, n_rest, rest, stats, _ = _run(xz, v, vt, 10.0, 2000)
    assert n_rest == 1 and tuple(rest[0, :2]) == (0, 1)
    # elastic bounces, each slower than the last (drag), until the rebound
    # is below rest_speed: 30 of them from the 0.2 U0 first impact
    assert events <= 40
    gap = xz[1, 1] - xz[0, 1] - 2.0
    assert abs(gap) < 1e-10  # the resting tolerance (1e-10 U0) over a step
    assert abs(v[0, 1] - v[1, 1]) < 1e-12  # no normal relative velocity
    # momentum of the pair relaxes to the mean terminal velocity (no wall)
    assert abs(v[0, 1] + 0.9) < 1e-9
    assert stats[1] > 0.0 and stats[2] >= 1


def test_pressed_pair_without_resting_chatters():
    # the storm the resting rule removes: the same pair, resting off
    xz, v, vt = _pressed_pair()
    events, n_rest, *_ = _run(xz, v, vt, 10.0, 2000, rest_speed=0.0)
    assert n_rest == 0
    # measured: 37 bounces by t = 100, 1067 by t = 200, 29946 by t = 300
    assert events > 1000


def test_pressed_column_of_ten_comes_to_rest():
    # a column of 10 spheres 0.05 apart, each settling 0.01 faster than the
    # one below it: every gap closes and stays closed
    z = 10.0 + 2.05 * np.arange(10)
    xz = np.column_stack([np.full(10, 3.0), z])
    vt = np.column_stack([np.zeros(10), -1.0 - 0.01 * np.arange(10)])
    v = vt.copy()
    events, n_rest, rest, stats, worst = _run(xz, v, vt, 10.0, 3000)
    assert n_rest == 9
    assert events <= 60
    gaps = np.diff(xz[:, 1]) - 2.0
    assert np.all(np.abs(gaps) < 1e-10)
    assert np.ptp(v[:, 1]) < 1e-9  # the column moves as one
    assert abs(v[:, 1].mean() - vt[:, 1].mean()) < 1e-9


def test_resting_pair_lets_go_when_the_field_pulls_it_apart():
    xz, v, vt = _pressed_pair()
    _, n_rest, rest, _, _ = _run(xz, v, vt, 10.0, 2000)
    assert n_rest == 1
    # now the lower sphere settles faster: the pair separates on the free
    # relaxation trajectory from zero relative velocity,
    # gap(t) = 0.2 t - 0.2 St' (1 - exp(-t/St'))
    vt[:] = [[0.0, -1.1], [0.0, -0.9]]
    gap0 = xz[1, 1] - xz[0, 1] - 2.0
    events, n_rest, *_ = _run(xz, v, vt, 10.0, 50, rest=rest, n_rest=n_rest)
    t = 5.0
    expected = 0.2 * t - 0.2 * 10.0 * (1.0 - math.exp(-t / 10.0))
    assert events == 0 and n_rest == 0
    assert abs((xz[1, 1] - xz[0, 1] - 2.0) - gap0 - expected) < 1e-9
    assert expected > REST_GAP


def test_resting_on_a_wall_sphere():
    # a sphere pressed by gravity onto a fixed sphere below it rests on it
    wall = np.array([[3.0, 10.0]])
    xz = np.array([[3.0, 12.3]])
    v = np.array([[0.0, -1.0]])
    vt = v.copy()
    events, n_rest, rest, _, _ = _run(xz, v, vt, 10.0, 2000, wall=wall)
    assert n_rest == 1 and tuple(rest[0, :2]) == (0, -2)
    assert events <= 200  # measured: 150 bounces from the 1 U0 first impact, then at rest
    assert abs(np.hypot(*(xz[0] - wall[0])) - 2.0) < 1e-10
    assert abs(v[0, 1]) < 1e-12


def _head_on(st, un, wet, rest_speed):
    """Relative normal velocity after one contact, over the approach speed."""
    # no field (v_t = 0): the pair is 1e-9 apart, so the approach speed at
    # contact is un to 1e-10 relative; both relax by exp(-dt/St') over the step
    xz = np.array([[3.0, 10.0], [3.0, 12.0 + 1e-9]])
    v = np.array([[0.0, 0.5 * un], [0.0, -0.5 * un]])
    vt = np.zeros((2, 2))
    dt = 0.01
    events, n_rest, *_ = _run(xz, v, vt, st, 1, dt=dt, wet=wet, rest_speed=rest_speed)
    assert events == 1
    return (v[1, 1] - v[0, 1]) / (un * math.exp(-dt / st)), n_rest


def test_wet_restitution_follows_the_impact_stokes_number():
    assert restitution(0.5, 10.0, False) == 1.0
    assert restitution(0.5, math.inf, True) == 1.0
    assert restitution(0.5, 10.0, True) == pytest.approx(math.exp(-WET_STOKES / 5.0), rel=1e-15)
    # St_impact = 5 (St' 10, u_n 0.5): e = exp(-7) = 9e-4, and the rebound
    # (4.6e-4 U0) is below the resting threshold: no rebound at all
    e5, n_rest = _head_on(10.0, 0.5, True, REST)
    assert e5 == 0.0 and n_rest == 1
    e5_raw, _ = _head_on(10.0, 0.5, True, 0.0)
    assert e5_raw == pytest.approx(math.exp(-7.0), rel=1e-6)
    # St_impact = 1000 (St' 1000, u_n 1): e = exp(-0.035) = 0.966, nearly elastic
    e1000, n_rest = _head_on(1000.0, 1.0, True, REST)
    assert n_rest == 0
    assert e1000 == pytest.approx(math.exp(-0.035), rel=1e-6)
    elastic, _ = _head_on(1000.0, 1.0, False, REST)
    assert elastic == pytest.approx(1.0, rel=1e-9)


def test_event_cap_is_counted():
    rng = np.random.default_rng(3)
    p = SimParams(hydro="none", st=math.inf, n=60, seed=2)
    xz = Simulation(p)._xz.copy()
    v = 3.0 * rng.normal(size=(60, 2))
    stats = np.zeros(3)
    ev, rep, depth, _ = advance_contacts(xz, v, v.copy(), NO_WALL, 6.0, 80.0, math.inf, 1.0, 5,
                                         False, 0.01, False, np.zeros((256, 3), np.int64), 0,
                                         stats)
    assert ev == 5 and stats[0] == 1.0


def test_simulation_counts_resting_and_continues_bitwise_from_its_state():
    p = SimParams(st=10.0, n=45, hydro="rpy", seed=1, dt=0.3, rest_speed=REST)
    s = Simulation(p)
    s.run(900.0)
    assert s.n_rest_events > 0 and s.rest_energy_removed > 0.0
    st = s.get_state()
    a = Simulation.from_state(p, st)
    b = Simulation.from_state(p, st)
    b.profile = True
    a.step(200)
    b.step(200)
    s.step(200)
    for k, x in s.get_state().items():
        assert np.array_equal(np.asarray(x), np.asarray(a.get_state()[k])), k
        assert np.array_equal(np.asarray(x), np.asarray(b.get_state()[k])), k
    assert s.min_gap() > -p.rest_overlap - 1e-9  # deferred rests stay within their bound
    # a state saved before resting existed still loads (no resting pairs)
    old = {k: v for k, v in st.items()
           if k not in ("rest", "n_event_cap_hits", "rest_energy_removed", "n_rest_events")}
    c = Simulation.from_state(p, old)
    assert c.n_resting == 0 and c.n_event_cap_hits == 0


def _kkt_violation(v0, v, pi, pj, pnx, pnz, pb, lam):
    """Largest violation of the projection's optimality conditions (U0)."""
    dv = v0.copy()
    u = np.empty(len(pi))
    for c in range(len(pi)):
        n = np.array([pnx[c], pnz[c]])
        dv[pi[c]] += lam[c] * n
        if pj[c] >= 0:
            dv[pj[c]] -= lam[c] * n
        u[c] = (v[pi[c]] - (v[pj[c]] if pj[c] >= 0 else 0.0)) @ n
    w = u - pb
    return max(np.abs(dv - v).max(),      # stationarity: v = v0 + J^T lambda
               max(0.0, -lam.min()),        # lambda >= 0
               max(0.0, -w.min()),          # u >= b
               np.abs(lam * w).max() / max(1.0, lam.max()))  # complementarity


def test_closed_ring_is_solved_exactly_where_gauss_seidel_stalls():
    from sim.collisions import _lcp_direct, _lcp_pgs, REST_SWEEPS, REST_TOL
    # a nearly straight ring (normals 5e-5 off x) whose spheres settle at
    # different speeds: holding it needs impulses of order 1 / angle^2 times
    # the approach, which projected Gauss-Seidel does not reach
    lx, lz = 6.0, 80.0
    xz = np.array([[1.0, 10.0], [3.0, 10.0 + 1e-4], [5.0, 10.0]])
    xz[1, 0] = 1.0 + math.sqrt(4.0 - 1e-8)
    xz[2, 0] = xz[1, 0] + math.sqrt(4.0 - 1e-8)
    lx = xz[2, 0] + 2.0 - 1.0  # sphere 2 touches sphere 0's image exactly
    pi = np.array([0, 1, 0]); pj = np.array([1, 2, 2])
    pnx, pnz = np.empty(3), np.empty(3)
    for c in range(3):
        d = xz[pi[c]] - xz[pj[c]]
        d[0] -= lx * round(d[0] / lx)
        r = np.hypot(*d)
        assert abs(r - 2.0) < 1e-12
        pnx[c], pnz[c] = d / r
    pb = np.zeros(3)
    v0 = np.array([[0.0, -1.0], [0.0, -1.01], [0.0, -1.0]])
    rows = np.arange(3)
    v, lam = v0.copy(), np.zeros(3)
    assert not _lcp_pgs(v, rows, pi, pj, pnx, pnz, pb, lam, REST_TOL, REST_SWEEPS)
    v, lam = v0.copy(), np.zeros(3)
    flags = np.zeros(3, np.int64)
    assert _lcp_direct(v, rows, pi, pj, pnx, pnz, pb, lam, REST_TOL, flags, 0) == 1
    # (A + 1e-12 I is solved: u moves by at most 1e-12 lambda, lambda ~ 67 here)
    assert _kkt_violation(v0, v, pi, pj, pnx, pnz, pb, lam) < 1e-10
    # the ring is locked: it settles as one, at the mean of its speeds
    # to the solver's accuracy: the normal speeds are held to REST_REG lambda
    # (6.7e-11 U0 here), which at normals 5e-5 off the x axis leaves the
    # settling speeds 2.0e-6 apart (measured); they start 1e-2 apart
    assert np.ptp(v[:, 1]) < 1e-5
    assert abs(v[:, 1].mean() - v0[:, 1].mean()) < 1e-12  # normal impulses keep momentum


def _closed_packing(rows):
    """A triangular packing, 3 abreast in the 6-wide cell (every row a ring closed
    through periodic x), and its touching pairs."""
    xz = np.array([[2.0 * k + (r % 2), 10.0 + math.sqrt(3.0) * r]
                   for r in range(rows) for k in range(3)])
    n = len(xz)
    rest = np.array([(i, j) for i in range(n) for j in range(i + 1, n)
                     if abs(np.hypot(*((xz[i] - xz[j]) - [6.0 * round((xz[i, 0] - xz[j, 0]) / 6.0), 0]))
                            - 2.0) < 1e-9])
    return xz, rest


def test_projection_of_random_clusters_meets_its_optimality_conditions():
    from sim.collisions import _components, _project_rest, _rest_rows
    rng = np.random.default_rng(5)
    # a triangular packing, 3 abreast in the 6-wide cell (every row a closed ring)
    rows = 6
    xz, rest = _closed_packing(rows)
    n = len(xz)
    assert len(rest) == 3 * rows + 6 * (rows - 1)  # 3 per ring, 6 between rows
    pi, pj, pnx, pnz, pb = _rest_rows(xz, NO_WALL, rest, len(rest), 6.0, 80.0, 0.1)
    first, order = _components(n, pi, pj, len(rest))
    assert len(first) == 2  # one cluster
    for _ in range(5):
        v0 = rng.normal(size=(n, 2))
        v = v0.copy()
        removed, worst, _ = _project_rest(v, pi, pj, pnx, pnz, pb, len(rest), first, order,
                                            np.zeros(len(rest), np.int64), 0, -1, -1)
        assert worst < 1e-10
        # the projection removes energy and moves v the least: any other
        # feasible velocity (here a rigid translation of the packing) is farther
        rigid = np.tile(v0.mean(axis=0), (n, 1))
        assert removed >= -1e-15
        assert np.sum((v - v0) ** 2) <= np.sum((rigid - v0) ** 2) + 1e-12



def test_v_started_from_v_t_s_pushing_rows_is_the_same_projection():
    # v_t is projected first and its pushing rows join v's first guess; the
    # projection is unique, so the guess may change the path but not v
    from sim.collisions import _components, _project_rest, _rest_rows
    rng = np.random.default_rng(11)
    xz, rest = _closed_packing(6)
    n, m = len(xz), len(rest)
    pi, pj, pnx, pnz, pb = _rest_rows(xz, NO_WALL, rest, m, 6.0, 80.0, 0.1)
    first, order = _components(n, pi, pj, m)
    hard = np.full(m, 1 << 2, np.int64)  # straight to the direct solve
    for _ in range(4):
        v0, vt0 = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
        flags = hard.copy()
        vt = vt0.copy()
        _, worst_t, _ = _project_rest(vt, pi, pj, pnx, pnz, pb, m, first, order, flags, 1, -1, -1)
        from_vt = flags.copy()
        assert ((from_vt >> 1) & 1).sum() > 0  # v_t's pushing rows, the guess
        v_a = v0.copy()
        _, worst_a, _ = _project_rest(v_a, pi, pj, pnx, pnz, pb, m, first, order, flags, 0, -1,
                                      -1, 1 << 1)
        v_b = v0.copy()
        _, worst_b, _ = _project_rest(v_b, pi, pj, pnx, pnz, pb, m, first, order, hard.copy(),
                                      0, -1, -1)
        assert max(worst_t, worst_a, worst_b) < 1e-10
        # both meet u >= b to 1e-10 and the projection is unique: the velocities
        # agree to that order (measured 1e-12 here)
        assert np.abs(v_a - v_b).max() < 1e-9


def test_a_ring_that_cannot_open_keeps_the_direct_solution():
    # a straight ring of 3 through the periodic x boundary, every pair 1e-7 a
    # too deep (b = 1e-6 U0 over dt 0.1): it cannot open all three contacts
    # (the normal speeds around a straight ring sum to zero), so no solver
    # holds it; the direct solve's proximal solution is kept (status 2), not
    # handed to Gauss-Seidel, which only moves the violation around
    from sim.collisions import _lcp_direct, _lcp_pgs, _project_rest, REST_SWEEPS, REST_TOL
    pi, pj = np.array([0, 1, 0]), np.array([1, 2, 2])
    pnx, pnz = np.array([-1.0, -1.0, 1.0]), np.zeros(3)
    pb = np.full(3, 1e-6)
    v0 = np.array([[0.0, -1.0], [0.0, -1.01], [0.0, -1.0]])
    rows = np.arange(3)
    v_d, lam = v0.copy(), np.zeros(3)
    assert _lcp_direct(v_d, rows, pi, pj, pnx, pnz, pb, lam, REST_TOL,
                       np.zeros(3, np.int64), 0) == 2
    v_g = v_d.copy()
    _lcp_pgs(v_g, rows, pi, pj, pnx, pnz, pb, lam, REST_TOL, REST_SWEEPS)
    assert np.abs(v_g - v_d).max() > 1e-8  # Gauss-Seidel would have moved it
    v = v0.copy()
    first, order = np.array([0, 3]), np.arange(3)
    flags = np.full(3, 1 << 2, np.int64)
    _, worst, direct = _project_rest(v, pi, pj, pnx, pnz, pb, 3, first, order, flags, 0, -1, -1)
    assert direct == 1 and np.array_equal(v, v_d)
    assert worst == pytest.approx(1e-6, rel=0.05)  # what is left, reported


def test_projected_newton_matches_pivoting_on_a_singular_cluster():
    # the packing above has 33 contacts on 18 spheres (A = J J^T singular);
    # both solvers of the shifted LCP (A + 1e-6 I, positive definite, so one
    # solution) must find the same impulses, and projected Newton from zero
    # must meet the LCP's conditions
    from sim.collisions import (_bfs_rows, _delassus_rows, _lcp_newton, _normal_speed,
                                _rest_rows, _sparse_mv, _sphere_rows)
    rng = np.random.default_rng(7)
    xz, rest = _closed_packing(6)
    n = len(xz)
    pi, pj, pnx, pnz, pb = _rest_rows(xz, NO_WALL, rest, len(rest), 6.0, 80.0, 0.1)
    rows = _bfs_rows(np.arange(len(rest)), pi, pj, n)
    start, of = _sphere_rows(rows, pi, pj, n)
    nb_ptr, nb, nbv, diag = _delassus_rows(rows, pi, pj, pnx, pnz, start, of)
    m, eps = len(rows), 1e-6
    dense = np.diag(diag + eps)
    for p in range(m):
        for t in range(nb_ptr[p], nb_ptr[p + 1]):
            dense[p, nb[t]] += nbv[t]
    assert np.allclose(dense, dense.T) and np.linalg.eigvalsh(dense - eps * np.eye(m)).min() < 1e-9
    for _ in range(5):
        v = rng.normal(size=(n, 2))
        q = np.array([_normal_speed(v, pi[c], pj[c], pnx[c], pnz[c]) - pb[c] for c in rows])
        x = np.zeros(m)
        work = (np.empty((m, m)), np.empty(m, np.int64), np.empty(m, np.int64),
                np.empty(m, np.int64), np.empty(m), np.empty(m, np.bool_))
        assert _lcp_newton(q, x, nb_ptr, nb, nbv, diag, eps, 1e-13, 1e-13, *work)
        w = np.empty(m)
        _sparse_mv(x, nb_ptr, nb, nbv, diag, eps, w)
        w += q
        assert x.min() >= 0.0 and w.min() >= -1e-13
        assert np.abs(x * w).max() <= 1e-13 * max(1.0, x.max())
        # the same solution by pivoting on its support (the LCP of a positive
        # definite matrix has exactly one)
        F = x > 0
        xf = np.zeros(m)
        xf[F] = np.linalg.solve(dense[np.ix_(F, F)], -q[F])
        assert np.abs(xf - x).max() < 1e-9


def _pressed_packing():
    # 18 spheres in rows of 3 closed through periodic x, 0.02 apart, each row
    # settling 0.01 U0 faster than the one below
    rows = 6
    xz = np.array([[2.0 * k + (r % 2), 10.0 + (math.sqrt(3.0) + 0.02) * r]
                   for r in range(rows) for k in range(3)])
    xz[:, 0] += 0.02 * np.repeat(np.arange(rows) % 2, 3)  # rows off their hollows in x
    vt = np.column_stack([np.zeros(len(xz)), -1.0 - 0.01 * np.repeat(np.arange(rows), 3)])
    return xz, vt.copy(), vt


def test_pressed_triangular_packing_rests_without_a_storm():
    # every row is a closed ring, the case projected Gauss-Seidel alone
    # could not hold. Measured (St' = 10, dt = 0.1): with resting 2181
    # events in the first 400 steps, then ~6.7 per step as rows slide
    # sideways in their hollows and pairs open past REST_GAP and rejoin;
    # without it 108 429 in 400 steps and ~1e4 per step by step 1000, with
    # event-cap hits and repaired overlaps of 1e-4
    xz, v, vt = _pressed_packing()
    events, n_rest, rest, stats, worst = _run(xz, v, vt, 10.0, 400)
    assert events < 3000
    xz_off, v_off, vt_off = _pressed_packing()
    events_off, *_ = _run(xz_off, v_off, vt_off, 10.0, 400, rest_speed=0.0, repairs_ok=True)
    assert events_off > 50_000
    late, n_rest, rest, stats, worst = _run(xz, v, vt, 10.0, 600, rest=rest, n_rest=n_rest)
    assert stats[0] == 0  # no step hit the event cap
    assert late < 10 * 600
    assert n_rest >= 30  # of the 33 contacts of the closed packing
    assert worst > -REST_SLOP  # deepest overlap at the end of any step (measured 3.3e-10)
    # the packing settles nearly as one (measured spread 4e-5 to 8e-5 U0;
    # without resting 2e-3 to 2e-2)
    assert np.ptp(v[:, 1]) < 1e-3


@pytest.mark.parametrize("label", ["a", "e"])
def test_resting_threshold_does_not_touch_st0_and_ballistic_runs(label):
    # resting acts at finite St' > 0 only: runs (a) (St' = 0) and (e)
    # (St' = inf) are bitwise those without it
    runs = [Simulation(SimParams.preset(label, seed=3, hydro="rpy", rest_speed=u))
            for u in (0.0, 0.01)]
    for s in runs:
        s.step(300)
    assert np.array_equal(runs[0].positions, runs[1].positions)
    assert np.array_equal(runs[0].velocities, runs[1].velocities)
    assert runs[1].n_rest_events == 0



def test_an_event_in_one_cluster_reprojects_that_cluster_alone_on_v_and_vt():
    # two closed packings far apart; an impulse on a sphere of the first is
    # held on its own cluster, on v and on v_t, and the second is untouched
    from sim.collisions import REST_MARKS, _hold_resting
    rng = np.random.default_rng(3)
    a, rest_a = _closed_packing(4)
    b = a + [0.0, 30.0]
    xz = np.vstack([a, b])
    na = len(a)
    pairs = np.vstack([rest_a, rest_a + na])
    rest = np.zeros((len(pairs) + 4, 3), np.int64)
    rest[:len(pairs), :2] = pairs
    m = len(pairs)
    n = len(xz)
    v = rng.normal(size=(n, 2))
    vt = rng.normal(size=(n, 2))
    vtc = vt.copy()
    rmark = np.empty((n, REST_MARKS), np.int64)
    rcount = np.zeros(n, np.int64)
    args = (NO_WALL, rest, m, 6.0, 80.0, 0.1, rmark, rcount)
    _hold_resting(xz, v, vt, vtc, *args)
    v[2] += [0.3, -0.7]  # an impulse on sphere 2 (first packing)
    v_before, vtc_before = v.copy(), vtc.copy()
    _, worst = _hold_resting(xz, v, vt, vtc, *args, 2, -1)
    assert worst <= 1e-10
    assert np.array_equal(v[na:], v_before[na:]) and np.array_equal(vtc[na:], vtc_before[na:])
    assert not np.allclose(v[:na], v_before[:na])
    # the first packing's v_t is projected afresh from vt: as a full hold does
    v_full, vtc_full = v_before.copy(), vt.copy()
    rest_full = rest.copy()
    _hold_resting(xz, v_full, vt, vtc_full, NO_WALL, rest_full, m, 6.0, 80.0, 0.1, rmark,
                  rcount)
    assert np.max(np.abs(vtc[:na] - vtc_full[:na])) < 1e-9
    assert np.max(np.abs(v[:na] - v_full[:na])) < 1e-9
