"""Relaxation of particle velocities towards their terminal velocities.

The relaxation of Ichiki (1995), sec. 2:  St' dv/dt = v_t - v,  dx/dt = v, with the
terminal velocity v_t held over a step. Its exact solution over a time tau,

    v(tau) = v_t + (v - v_t) exp(-tau/St')
    x(tau) = x + v_t tau + St' (v - v_t) (1 - exp(-tau/St')),

is stable for every tau/St' and composes exactly: advancing by tau1 then by
tau2 equals advancing by tau1 + tau2. St' = 0 is the kinematic limit
v = v_t; St' = inf is ballistic motion, x(tau) = x + v tau.

The explicit Euler and classical RK4 steps of the same equations are kept
for the time-step benchmark (they are not used by the simulation).
"""

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def relax_factors(tau, st):
    """(g, e) with e = exp(-tau/St') and g = St'(1 - e), the exact-update weights.

    St' = 0 gives (0, 0); St' = inf gives (tau, 1). ``-expm1`` keeps g
    accurate when tau << St'.
    """
    if st == 0.0:
        return 0.0, 0.0
    if math.isinf(st):
        return tau, 1.0
    e = math.exp(-tau / st)
    g = -st * math.expm1(-tau / st)
    return g, e


@njit(cache=True)
def relax_exact(x, v, vt, tau, st):
    """Exact update of (x, v) over tau (arrays of any equal shape), in place.

    Equation: the module docstring's exact solution of St' dv/dt = v_t - v.
    For St' = 0, v is set to v_t and x moves with it.
    """
    xf = x.ravel()
    vf = v.ravel()
    vtf = vt.ravel()
    if st == 0.0:
        for k in range(xf.size):
            vf[k] = vtf[k]
            xf[k] += vtf[k] * tau
        return
    g, e = relax_factors(tau, st)
    ballistic = math.isinf(st)
    for k in range(xf.size):
        if ballistic:
            xf[k] += vf[k] * tau
        else:
            dv = vf[k] - vtf[k]
            xf[k] += vtf[k] * tau + dv * g
            vf[k] = vtf[k] + dv * e


def relax_euler(x, v, vt, dt, st):
    """Explicit Euler step (benchmark only): stable only for dt < 2 St'."""
    a = (vt - v) / st
    return x + dt * v, v + dt * a


def relax_rk4(x, v, vt, dt, st):
    """Classical RK4 step of the linear relaxation (benchmark only)."""
    def f(v_):
        return (vt - v_) / st
    k1v = f(v)
    k1x = v
    k2v = f(v + 0.5 * dt * k1v)
    k2x = v + 0.5 * dt * k1v
    k3v = f(v + 0.5 * dt * k2v)
    k3x = v + 0.5 * dt * k2v
    k4v = f(v + dt * k3v)
    k4x = v + dt * k3v
    x_new = x + dt / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
    v_new = v + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return x_new, v_new


__all__ = ["relax_exact", "relax_factors", "relax_euler", "relax_rk4", "np"]
