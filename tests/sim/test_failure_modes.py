"""Where methods fail, and what the product answers instead.

One test per case of the issue. Each shows the naive method failing (or the
edge being reached) and checks the product's answer: the right number or a
clear error, never a silent NaN or a hang. Hang guards use pytest-timeout
(a hang becomes a failure; no test asserts a duration).
"""

import math

import numpy as np
import pytest

from sim import SimParams, Simulation, ewald
from sim.hydro import HydroError, terminal_velocities
from sim.integrate import relax_euler, relax_exact, relax_rk4
from sim.lubrication import lub_correction, rpy_inverse_scalars, self_image_correction

BOX = (6.0, 2.0, 80.0)


def _pos(xz):
    """(N, 2) in-plane centres -> (N, 3) monolayer positions."""
    xz = np.asarray(xz, dtype=float)
    return np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])


# --------------------------------------------------------------------------
# 1. explicit Euler past its limit
# --------------------------------------------------------------------------

@pytest.mark.parametrize("st", [0.1, 1.0, 10.0, 100.0])
def test_explicit_euler_diverges_past_two_st_while_exact_update_stays_bounded(st):
    # St' dv/dt = v_t - v: Euler multiplies v - v_t by (1 - dt/St') per step,
    # so it diverges for dt > 2 St'; RK4's factor 1 - z + z^2/2 - z^3/6 + z^4/24
    # (z = dt/St') exceeds 1 past z = 2.785. The exact update multiplies by
    # exp(-dt/St') < 1 for every dt.
    vt = np.array([0.0, -1.0])
    n_steps = 40

    def run(step, dt):
        x, v = np.zeros(2), np.zeros(2)
        for _ in range(n_steps):
            x, v = step(x, v, dt)
        return x, v

    def euler(x, v, dt):
        return relax_euler(x, v, vt, dt, st)

    def rk4(x, v, dt):
        return relax_rk4(x, v, vt, dt, st)

    def exact(x, v, dt):
        x, v = x.copy(), v.copy()
        relax_exact(x, v, vt, dt, st)
        return x, v

    _, v_bad = run(euler, 2.5 * st)
    _, v_ok = run(euler, 1.9 * st)
    assert abs(v_bad[1] - vt[1]) > 1e6          # 1.5^40 = 1.1e7
    assert abs(v_ok[1] - vt[1]) < 0.02           # 0.9^40 = 0.015
    _, v_rk_bad = run(rk4, 3.0 * st)
    _, v_rk_ok = run(rk4, 2.5 * st)
    assert abs(v_rk_bad[1] - vt[1]) > 1e4        # 1.375^40 = 3.4e5
    assert abs(v_rk_ok[1] - vt[1]) < 1e-6        # 0.648^40 = 3e-8
    for factor in (2.5, 10.0, 1e3):
        dt = factor * st
        x, v = run(exact, dt)
        t = n_steps * dt
        # analytic solution from rest: v = v_t (1 - e^(-t/St')),
        # x = v_t t - St' v_t (1 - e^(-t/St'))
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(v))
        assert abs(v[1] - vt[1] * (1.0 - math.exp(-t / st))) < 1e-12
        x_exact = vt[1] * t - st * vt[1] * (1.0 - math.exp(-t / st))
        assert abs(x[1] - x_exact) < 1e-12 * abs(x_exact)


# --------------------------------------------------------------------------
# 2. lubrication at gap 1e-12 and at exact contact (self-images)
# --------------------------------------------------------------------------

def test_lubrication_at_gap_1e12_is_floored_and_finite():
    # evaluated at max(s - 2, gap_min): a 1e-12 gap with the default floor
    # gives exactly the values at the floor
    at_floor = lub_correction(2.0, 1e-6)                     # exact contact
    assert all(math.isfinite(c) for c in at_floor)
    assert lub_correction(2.0 + 1e-12, 1e-6) == at_floor
    assert lub_correction(2.0 - 1e-3, 1e-6) == at_floor      # even overlapping
    # with the floor at 1e-12 the singular term is resolved: X11A ~ 1/(4 xi)
    # (Jeffrey & Onishi 1984, eq. 3.17)
    s = 2.0 + 1e-12
    xi = s - 2.0  # 1.0000889e-12 in binary
    d11x, d12x, d11y, d12y = lub_correction(s, 1e-12)
    assert all(math.isfinite(c) for c in (d11x, d12x, d11y, d12y))
    assert abs(d11x * 4.0 * xi - 1.0) < 1e-9
    assert abs(d12x * 4.0 * xi + 1.0) < 1e-9
    # Y11A ~ (1/6) ln(1/xi): 4.6 at xi = 1e-12, still modest
    assert abs(d11y - math.log(1.0 / xi) / 6.0) < 1.0


def test_self_image_correction_is_finite_at_exact_contact():
    # Ly = 2: a sphere touches its own y-image. Only X11A + X12A enters, whose
    # contact value 0.64514 is the Stimson & Jeffery (1926) drag factor of two
    # touching spheres (0.645; sim.lubrication docstring: 0.64514), minus the
    # inverse RPY sum XA11 + XA12 at s = 2, (256 - 160)/156.
    cx, cy = self_image_correction(2.0)
    assert math.isfinite(cx) and math.isfinite(cy)
    xa11, xa12, ya11, ya12 = rpy_inverse_scalars(2.0)
    assert abs((cx + xa11 + xa12) - 0.64514) < 2e-4
    assert abs(xa11 + xa12 - 96.0 / 156.0) < 1e-12
    with pytest.raises(ValueError, match="s must be >= 2"):
        self_image_correction(1.9)


def test_sd_with_touching_self_images_pair_at_contact_and_at_gap_1e12_has_no_nan():
    xz = [[1.5, 10.0], [1.5, 12.0],            # exact contact (s = 2.0)
          [4.5, 30.0], [4.5, 32.0 + 1e-12],    # gap 1e-12
          [3.0, 60.0]]
    v = terminal_velocities(_pos(xz), BOX, "sd")
    assert np.all(np.isfinite(v))
    # the touching pairs settle together: the lubrication film barely drains
    for i, j in ((0, 1), (2, 3)):
        assert abs(v[i, 2] - v[j, 2]) < 1e-4
    # and faster than the lone sphere (a pair drags less per sphere)
    assert v[0, 2] < v[4, 2] and v[2, 2] < v[4, 2]


# --------------------------------------------------------------------------
# 3. overlapping input configurations
# --------------------------------------------------------------------------

def test_overlapping_positions_are_a_value_error_naming_the_pair():
    p = SimParams(n=3, hydro="none")
    with pytest.raises(ValueError, match=r"spheres 0 and 2 are 1\.5 apart"):
        Simulation(p, positions=_pos([[3.0, 10.0], [3.0, 40.0], [3.0, 11.5]]))
    # through the periodic boundary: x = 0.3 and x = 5.5 are 0.8 apart
    with pytest.raises(ValueError, match=r"spheres 1 and 2 are 0\.8 apart"):
        Simulation(p, positions=_pos([[3.0, 40.0], [0.3, 10.0], [5.5, 10.0]]))
    # against the fixed wall column at x = 0
    pw = SimParams(n=1, hydro="none", wall=True)
    with pytest.raises(ValueError, match="sphere 0 and wall sphere"):
        Simulation(pw, positions=_pos([[1.0, 20.5]]))
    # touching (distance exactly 2) is allowed
    Simulation(p, positions=_pos([[3.0, 10.0], [3.0, 40.0], [3.0, 12.0]]))


def test_sd_terminal_velocities_refuse_overlapping_positions():
    # The public function must not turn an overlap into a lubrication force
    # at the gap floor (a silently wrong number): like Simulation, it names
    # the pair. (rpy is defined for overlaps: the RPY overlap form.)
    pos = _pos([[3.0, 10.0], [3.0, 40.0], [3.0, 11.5]])
    with pytest.raises(ValueError, match="0 and 2"):
        terminal_velocities(pos, BOX, "sd")
    v = terminal_velocities(pos, BOX, "rpy")
    assert np.all(np.isfinite(v))


# --------------------------------------------------------------------------
# 4. Ewald with an extreme splitting parameter
# --------------------------------------------------------------------------

# One sphere in a cubic cell, RPY Ewald, exact for L >= 2 (Hasimoto 1959;
# Beenakker 1986):
# 1 - 2.8372974794806/L + (4 pi/3)/L^3; L = 10 gives 0.7204590423.
_SINGLE_L10 = 1.0 - 2.8372974794806 / 10.0 + (4.0 * math.pi / 3.0) / 10.0 ** 3


@pytest.mark.parametrize("xi", [0.02, 0.1, 3.0])
def test_ewald_is_independent_of_a_far_from_optimal_splitting_parameter(xi):
    m = ewald.periodic_mobility(np.array([[1.0, 2.0, 3.0]]), (10.0, 10.0, 10.0),
                                tol=1e-10, xi=xi)
    assert abs(m[2, 2] - _SINGLE_L10) < 1e-9
    assert abs(m[0, 1]) < 1e-12


@pytest.mark.timeout(30)
@pytest.mark.parametrize("xi", [1e-3, 30.0])
def test_ewald_refuses_a_splitting_parameter_that_needs_too_many_terms(xi):
    # xi = 30 in a 10^3 cell needs k up to ~410 (1e9 reciprocal vectors),
    # xi = 1e-3 real-space images out to ~6000 a: minutes to hours of
    # summing. The product must refuse at once, naming xi.
    with pytest.raises(ValueError, match="xi"):
        ewald.ewald_parameters((10.0, 10.0, 10.0), 1e-10, xi)
    with pytest.raises(ValueError, match="xi"):
        ewald.periodic_mobility(np.array([[1.0, 2.0, 3.0]]), (10.0, 10.0, 10.0),
                                tol=1e-10, xi=xi)


# --------------------------------------------------------------------------
# 5. nearly singular resistance matrix in a tight cluster
# --------------------------------------------------------------------------

def _hex_cluster(gap):
    """Seven spheres: one in the middle, six around it at surface gap ``gap``."""
    d = 2.0 + gap
    ang = np.arange(6) * np.pi / 3.0
    xz = np.vstack([[0.0, 0.0], np.column_stack([d * np.cos(ang), d * np.sin(ang)])])
    return _pos(xz + [3.0, 40.0])


@pytest.mark.parametrize("gap", [0.0, 1e-12])
@pytest.mark.parametrize("gap_min", [1e-6, 1e-9, 1e-12])
def test_tight_cluster_is_solved_and_moves_rigidly(gap, gap_min):
    # R's condition number grows like 0.35 / gap_min (3.5e12 at 1e-12)
    v = terminal_velocities(_hex_cluster(gap), BOX, "sd", gap_min=gap_min)
    assert np.all(np.isfinite(v))
    # the seven spheres settle as one body: spread ~ 2 gap_min (measured),
    # or round-off (~3e-7) once cond(R) ~ 1e12
    assert np.ptp(v[:, 2]) < max(10.0 * gap_min, 1e-6)
    # the cluster speed converges as the floor goes to zero: the values at
    # gap_min 1e-6, 1e-9 and 1e-12 agree to 1.4e-5 relative (measured)
    v_ref = terminal_velocities(_hex_cluster(gap), BOX, "sd", gap_min=1e-9)
    assert abs(v[0, 2] / v_ref[0, 2] - 1.0) < 1e-4


def test_gap_floor_below_round_off_is_refused_or_still_right():
    # At gap_min = 1e-15, cond(R) ~ 4e15 ~ 1/eps: the Cholesky solve still
    # "succeeds" but the cluster speed is off by 0.5-1 % (measured: -0.14920
    # with the table, -0.14993 with the direct sum, against -0.14837). The
    # product must refuse such a floor (ValueError naming gap_min) or raise
    # HydroError, not return the wrong number.
    v_ref = terminal_velocities(_hex_cluster(0.0), BOX, "sd", gap_min=1e-9)
    try:
        v = terminal_velocities(_hex_cluster(0.0), BOX, "sd", gap_min=1e-15)
    except (ValueError, HydroError) as exc:
        assert "gap_min" in str(exc) or isinstance(exc, HydroError)
        return
    assert abs(v[0, 2] / v_ref[0, 2] - 1.0) < 1e-3


# --------------------------------------------------------------------------
# 6. a time step that would tunnel two spheres through each other
# --------------------------------------------------------------------------

def _with_state(params, xz, v):
    s = Simulation(params, positions=_pos(xz))
    st = s.get_state()
    st["v"] = np.asarray(v, dtype=float)
    return Simulation.from_state(params, st)


def test_event_sweep_stops_a_pair_that_one_step_would_tunnel_through():
    p = SimParams(n=2, st=math.inf, hydro="none", dt=5.0)
    xz = np.array([[3.0, 10.0], [3.0, 20.0]])
    v = np.array([[0.0, 10.0], [0.0, -10.0]])
    # the naive update x + v dt swaps their order: they pass through
    naive = xz + v * p.dt
    assert naive[0, 1] > naive[1, 1] + 2.0
    s = _with_state(p, xz, v)
    s.step(1)
    # head on at t = 0.4, and again through the periodic image
    assert s.n_collisions == 2 and s.n_repairs == 0
    assert s.min_gap() > -1e-9
    assert abs(np.sum(s.velocities ** 2) - 200.0) < 1e-9
    assert np.allclose(s.velocities.sum(axis=0), 0.0, atol=1e-12)


def test_event_sweep_stops_tunnelling_on_curved_relaxation_trajectories():
    # St' = 10 with v far from v_t: curved paths; dt = 20 would carry each
    # sphere ~60 a if nothing stopped them
    p = SimParams(n=4, st=10.0, hydro="none", dt=20.0)
    xz = [[1.5, 10.0], [1.5, 16.0], [4.5, 50.0], [4.0, 58.0]]
    v = [[0.0, 6.0], [0.0, -6.0], [0.5, 4.0], [-0.5, -4.0]]
    s = _with_state(p, xz, v)
    for _ in range(5):
        s.step(1)
        assert s.min_gap() > -1e-9
    assert s.n_collisions >= 2 and s.n_repairs == 0
    assert np.all(np.isfinite(s.positions)) and np.all(np.isfinite(s.velocities))


# --------------------------------------------------------------------------
# 7. N at the packing limit
# --------------------------------------------------------------------------

@pytest.mark.timeout(20)
def test_n_beyond_the_densest_packing_is_refused_at_once():
    # 6 x 80 cell: hexagonal packing holds 0.9069 * 480 / pi = 138.6 discs
    with pytest.raises(ValueError, match="densest disc packing"):
        Simulation(SimParams(n=139, hydro="none"))


@pytest.mark.timeout(20)
def test_n_random_addition_cannot_reach_is_refused_within_its_budget():
    # area fraction 0.785: below hexagonal packing, far above the random
    # sequential addition jamming limit 0.547 (Feder 1980): a clear error
    # after the ~1 s placement budget, not a hang
    with pytest.raises(ValueError, match="random addition"):
        Simulation(SimParams(n=120, hydro="none"))
