"""The compiled stepping path (sim.stepper) and the nogil LAPACK kernels."""

import sys
import threading
import time

import numpy as np
import pytest

from sim import SimParams, Simulation
from sim.linalg import HydroError, potrf_potri, potrf_potrs

CASES = [
    dict(hydro="sd"),
    dict(hydro="sd", wall=True),
    dict(hydro="rpy"),
    dict(hydro="rpy", wall=True),
    dict(hydro="none"),
    dict(hydro="sd", st=0.0),
    dict(hydro="sd", st=float("inf")),
    dict(hydro="sd", hydro_every=2, hydro_move=0.05),
    dict(hydro="sd", st=1.0, dt=0.3, r_lub=8.0),
    dict(hydro="sd", st=1.0, rest_speed=0.01, wall=True),
    dict(hydro="sd", restitution="wet", rest_speed=0.01),
]


def _params(**kw):
    base = dict(st=10.0, n=30, seed=4)
    base.update(kw)
    return SimParams(**base)


@pytest.mark.parametrize("case", CASES, ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()))
def test_compiled_path_is_bitwise_the_profiled_path(case):
    p = _params(**case)
    fast, slow = Simulation(p), Simulation(p)
    slow.profile = True
    timed = dict(fast.timings)
    for n in (1, 7, 150):  # several calls: v_t updates straddle call boundaries
        fast.step(n)
        slow.step(n)
    a, b = fast.get_state(), slow.get_state()
    for k in a:
        assert np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k
    assert fast.n_collisions == slow.n_collisions
    if case.get("st", 10.0) != 0.0 and case["hydro"] != "none":
        assert fast.n_collisions > 0  # the event sweep took part
    # only the profiled path times its parts
    assert fast.timings == timed
    assert slow.timings["collisions"] > 0.0


def test_st_change_between_calls_matches():
    p = _params(hydro="sd")
    fast, slow = Simulation(p), Simulation(p)
    slow.profile = True
    for st in (10.0, 0.0, 3.0, float("inf"), 1.0):
        fast.st = slow.st = st
        fast.step(40)
        slow.step(40)
    assert np.array_equal(fast.get_state()["xz"], slow.get_state()["xz"])
    assert np.array_equal(fast.get_state()["v"], slow.get_state()["v"])


@pytest.mark.parametrize("profile", [False, True])
def test_step_sampled_is_repeated_step(profile):
    p = _params(hydro="rpy", wall=True, seed=6)
    a, b = Simulation(p), Simulation(p)
    a.profile = profile
    res = a.step_sampled(25, 3)
    pos, vel, ncoll = [], [], []
    for _ in range(25):
        b.step(3)
        pos.append(b.positions)
        vel.append(b.velocities)
        ncoll.append(b.n_collisions)
    assert np.array_equal(res.positions, np.array(pos))
    assert np.array_equal(res.velocities, np.array(vel))
    assert np.array_equal(res.n_collisions, np.array(ncoll))
    assert np.array_equal(res.step, 3 * np.arange(1, 26))
    assert a.step_count == b.step_count == 75
    assert ncoll[-1] > 0
    assert np.array_equal(a.get_state()["vt"], b.get_state()["vt"])


def test_step_sampled_refuses_bad_counts():
    s = Simulation(_params(hydro="none"))
    with pytest.raises(ValueError, match="n_samples and every"):
        s.step_sampled(0, 3)
    with pytest.raises(ValueError, match="n_samples and every"):
        s.step_sampled(2, 0)


def test_failed_factorisation_raises_and_keeps_the_samples():
    """A mobility matrix that is not positive definite (here: a negative
    self mobility slipped into the compiled path's table arguments) stops
    the call with the HydroError of the profiled path, after the samples
    taken before the failure, and the counters match the steps done."""
    s = Simulation(_params(hydro="sd", hydro_every=10))
    s.step(3)
    args = list(s._kernel_args)
    args[7] = -1.0  # self mobility xx: the first pivot of dpotrf is negative
    s._kernel_args = tuple(args)
    # v_t was computed at step 0; the next update is due at step 10, in the
    # 3rd sample of 3 steps from here (steps 3-5, 6-8, 9-11)
    with pytest.raises(HydroError, match="the mobility matrix is not positive definite "
                       r"\(leading minor 1 of the in-plane matrix, sphere 0\)") as ei:
        s.step_sampled(5, 3)
    part = ei.value.samples
    assert list(part.step) == [6, 9] and len(part) == 2
    assert part.positions.shape == (2, 30, 3)
    assert s.step_count == 10  # steps 3-9 done; step 10 needed the failed v_t
    with pytest.raises(HydroError, match="the mobility matrix"):
        s.step(1)
    assert s.step_count == 10


def test_potrf_kernels_match_numpy_on_a_leading_block():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(9, 9))
    a = a @ a.T + 9 * np.eye(9)
    inv = a.copy()
    assert potrf_potri(inv, 9) == 0
    assert np.allclose(np.triu(inv), np.triu(np.linalg.inv(a)), rtol=1e-12, atol=1e-14)
    # the leading 6 x 6 block, addressed in place through the leading dimension
    work = a.copy()
    b = np.arange(1.0, 7.0)
    assert potrf_potrs(work, 6, b) == 0
    assert np.allclose(b, np.linalg.solve(a[:6, :6], np.arange(1.0, 7.0)), rtol=1e-12)
    assert np.array_equal(work[6:, :], a[6:, :])  # outside the block: untouched
    # not positive definite: LAPACK's info names the failing minor
    bad = np.diag([1.0, 2.0, -1.0, 4.0])
    assert potrf_potri(bad.copy(), 4) == 3
    assert potrf_potrs(bad.copy(), 4, np.ones(4)) == 3


def test_compiled_step_lets_other_python_threads_run():
    """While a thread is inside Simulation.step, the GIL is free.

    With a switch interval of 100 s, a thread holding the GIL through a
    long call keeps every other thread out until it returns; here the main
    thread must run Python many times while the stepping thread is still
    inside one call of ``step``. (The main thread's loop sleeps 0 s, which
    releases the GIL, so the stepping thread gets it back when it needs it.)
    """
    p = SimParams(st=10.0, n=120, box=(6.0, 2.0, 320.0), hydro="sd", seed=1)
    sim_ = Simulation(p)
    sim_.step(2)  # compiled, table built
    state = {"started": False, "done": False}

    def work():
        state["started"] = True
        sim_.step(60)
        state["done"] = True

    old = sys.getswitchinterval()
    sys.setswitchinterval(100.0)
    try:
        th = threading.Thread(target=work)
        th.start()
        while not state["started"]:
            time.sleep(0)
        ran = 0
        while not state["done"]:
            ran += 1
            time.sleep(0)
        th.join()
    finally:
        sys.setswitchinterval(old)
    # a loop turn takes microseconds, the call ~0.3 s; a GIL held through
    # the call would allow a turn or two
    assert ran > 200
