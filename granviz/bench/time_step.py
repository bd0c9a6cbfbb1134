"""Chart 2 of ``granviz bench --out DIR``: the relaxation error against the time step.

One sphere relaxes from rest towards its terminal velocity,
St' dv/dt = v_t - v (Ichiki 1995; the simulation holds v_t over a step). The
exact update of :func:`sim.integrate.relax_exact`, explicit Euler and RK4
step it at dt from 0.01 St' to 100 St', and each is compared with the
analytic solution. Explicit Euler is stable only for dt < 2 St' and RK4 for
dt < 2.785 St' (the stability interval of the classical RK4 on the negative
real axis); the exact update is bounded at any dt.
"""

from __future__ import annotations

import math

import numpy as np

from granviz.bench.measure import new_figure, save_figure

__all__ = ["chart_time_step", "plot_time_step"]


def _analytic_relaxation(t, st, amp, omega):
    """v(t) of St' dv/dt = v_t(t) - v, v(0) = 0, v_t = -1 + amp sin(omega t)."""
    e = math.exp(-t / st)
    w = omega * st
    forced = math.sin(omega * t) - w * math.cos(omega * t) + w * e
    return -(1.0 - e) + amp / (1.0 + w * w) * forced


def _integrate(method, st, dt, t_end, amp, omega, cap=1e8, min_steps=100):
    """(max |v_n - v(t_n)| in U0, diverged) of one method stepped at dt to t_end."""
    from sim.integrate import relax_euler, relax_exact, relax_rk4

    # at least min_steps: an instability needs steps to show, whatever dt
    n = max(min_steps, int(math.ceil(t_end / dt - 1e-9)))
    xa = np.zeros(1)
    va = np.zeros(1)
    vta = np.zeros(1)
    x = v = 0.0
    worst = 0.0
    for i in range(n):
        vt = -1.0 + amp * math.sin(omega * i * dt)  # held over the step
        if method == "exact":
            vta[0] = vt
            relax_exact(xa, va, vta, dt, st)
            v = float(va[0])
        elif method == "euler":
            x, v = relax_euler(x, v, vt, dt, st)
        else:
            x, v = relax_rk4(x, v, vt, dt, st)
        err = abs(v - _analytic_relaxation((i + 1) * dt, st, amp, omega))
        if not err <= cap:  # also catches nan
            return cap, True
        worst = max(worst, err)
    return worst, False


def chart_time_step(quick=False):
    """Chart 2 data: error of the relaxation velocity against dt.

    One sphere from rest, St' dv/dt = v_t - v (the relaxation of
    :mod:`sim.integrate`), two cases:
    constant v_t = -1, and v_t = -1 + 0.3 sin(2 pi t / 20) held over each
    step at its start value (as the simulation holds v_t; period 20 a/U0 ~
    the time a cluster takes to pass a sphere). Error: max over the steps
    (up to t_end, and at least 100 steps) of |v_n - v(t_n)| against the
    analytic solution, U0; a run whose error passes 1e8 is marked diverged.
    """
    sts = (0.1, 1.0, 10.0, 100.0)
    ratios = np.geomspace(1e-2, 1e2, 13 if quick else 41)
    cases = {"constant": (0.0, 0.0), "varying": (0.3, 2.0 * math.pi / 20.0)}
    out = {"st": sts, "cases": {}, "limits": {"euler": 2.0, "rk4": 2.785},
           "methods": ["exact", "euler", "rk4"]}
    for name, (amp, om) in cases.items():
        per_st = {}
        for st in sts:
            t_end = 20.0 * st if name == "constant" else max(5.0 * st, 60.0)
            dts = ratios * st
            res = {}
            for m in ("exact", "euler", "rk4"):
                errs, div = [], []
                for dt in dts:
                    if t_end / dt > (2e4 if quick else 1e5):
                        errs.append(float("nan"))
                        div.append(False)
                        continue
                    e, d = _integrate(m, st, dt, t_end, amp, om)
                    errs.append(e)
                    div.append(d)
                res[m] = {"error": errs, "diverged": div}
            per_st[str(st)] = {"dt": dts, "t_end": t_end, **res}
        out["cases"][name] = per_st
    return out


def plot_time_step(res, path):
    """Draw chart 2 from :func:`chart_time_step`'s result ``res`` into the PNG ``path``."""
    fig = new_figure((17.0, 8.0))
    axs = fig.subplots(2, 4, sharey="row")
    lims = {"constant": (1e-17, 3e8), "varying": (1e-6, 3e8)}
    colors = {"exact": "tab:green", "euler": "tab:red", "rk4": "tab:blue"}
    names = {"exact": "exact update", "euler": "explicit Euler", "rk4": "RK4"}
    titles = {"constant": "constant v_t", "varying": "v_t = -1 + 0.3 sin(2 pi t/20), held per step"}
    for row, case in enumerate(("constant", "varying")):
        for col, st in enumerate(res["st"]):
            ax = axs[row, col]
            d = res["cases"][case][str(st)]
            dts = np.asarray(d["dt"])
            for m in ("exact", "euler", "rk4"):
                e = np.array([np.nan if v is None else v for v in d[m]["error"]], float)
                dv = np.asarray(d[m]["diverged"], bool)
                y = np.maximum(e, 1e-17)
                ax.plot(dts, y, "-o", ms=3, color=colors[m], label=names[m])
                if dv.any():
                    ax.scatter(dts[dv], y[dv], marker="x", s=40, color=colors[m])
            ax.axvline(2.0 * st, color="tab:red", ls=":", lw=1)
            ax.axvline(2.785 * st, color="tab:blue", ls=":", lw=1)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_ylim(*lims[case])
            ax.set_title(f"St' = {st:g}: {titles[case]}" if col == 0 else f"St' = {st:g}",
                         fontsize=10)
            ax.grid(True, alpha=0.3)
            if row == 1:
                ax.set_xlabel("dt (a/U0)")
            if col == 0:
                ax.set_ylabel("max |v - v_exact| (U0)")
    axs[0, 0].legend(fontsize=8, loc="upper left")
    fig.suptitle("Time step: one relaxing sphere against the analytic solution "
                 "(explicit Euler diverges past dt = 2 St'; the exact update stays bounded)\n"
                 "dotted lines: dt = 2 St' (Euler limit) and 2.785 St' (RK4 limit); "
                 "x: diverged (error > 1e8); at least 100 steps per point", fontsize=11)
    return save_figure(fig, path)
