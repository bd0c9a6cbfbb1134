"""Chart 4 of ``granviz bench --out DIR``: the periodic mobility product against peers.

The product M F of the periodic Rotne-Prager-Yamakawa mobility (Beenakker
1986 Ewald sum) with a force on every sphere, three implementations on the
same configuration at the same accuracy: this code's :mod:`sim.ewald`
(numba), its plain numpy twin (:mod:`granviz.bench.ewald_numpy`), and
pystokes' periodic module (``pystokes.periodic.Rbm.mobilityTT``; R. Singh
and R. Adhikari, J. Open Source Softw. 2020), which is optional: when it
cannot be imported or run the JSON says why. pystokes supports only cubic
cells, so the configuration is random non-overlapping spheres in a cube.
Times are medians of interleaved repeats
(:func:`granviz.bench.measure.interleaved_seconds`); ratios are
peer / this code.
"""

from __future__ import annotations

import math

import numpy as np

from granviz.bench.measure import interleaved_seconds, log, new_figure, save_figure

__all__ = ["chart_peers", "plot_peers", "pystokes_status"]


def _random_cube(n, side, seed):
    """(n, 3) centres of non-overlapping unit spheres in a periodic cube of side ``side``."""
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        c = rng.random(3) * side
        ok = True
        for q in pts:
            d = c - q
            d -= side * np.round(d / side)
            if d @ d < 4.0 * 1.0001:
                ok = False
                break
        if ok:
            pts.append(c)
    return np.array(pts)


def pystokes_status():
    """(pystokes.periodic, version, None) if pystokes imports and runs, else (None, None, error).

    Also loads pystokes' OpenMP runtime: call it before the thread limit of
    :func:`granviz.bench.measure.one_thread` is set.
    """
    try:
        import pystokes  # noqa: F401
        import pystokes.periodic as pp
        v = np.zeros(3)
        pp.Rbm(radius=1.0, particles=1, viscosity=1.0 / (6.0 * np.pi), boxSize=10.0).mobilityTT(
            v, np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 1.0]))
        return pp, getattr(pystokes, "__version__", "unknown"), None
    except Exception as exc:  # any failure to import or run is the finding
        return None, None, f"{type(exc).__name__}: {exc}"


def chart_peers(quick=False, repeats=5):
    """Chart 4 data: the periodic RPY mobility product M F, three implementations.

    Same configuration (random non-overlapping spheres in a cubic cell:
    pystokes' periodic module supports only cubes) and the same accuracy:
    each implementation's velocities are compared with this code's at
    tol 1e-13; pystokes' lattice sums (Nb image boxes, Nm Fourier modes at
    its own xi = sqrt(pi)/L) are raised until its error is at most ``tol``.
    Times are medians, single thread; ratios are peer / this code.
    """
    from sim import ewald

    from granviz.bench.ewald_numpy import periodic_mobility_numpy

    pp, version, error = pystokes_status()
    configs = [(30, 10.0)] if quick else [(30, 10.0), (100, 15.0)]
    tols = (1e-6,) if quick else (1e-6, 1e-10)
    reps = max(2, min(repeats, 3) if quick else repeats)
    out = {"pystokes": {"version": version, "error": error}, "cases": []}
    for n, side in configs:
        pos = _random_cube(n, side, seed=1)
        box = (side, side, side)
        f = np.zeros(3 * n)
        f[2::3] = -1.0
        v_ref = ewald.periodic_mobility(pos, box, tol=1e-13) @ f
        for tol in tols:
            case = {"n": n, "side": side, "tol": tol,
                    "volume_fraction": n * 4.0 * math.pi / 3.0 / side ** 3}
            fns = {"ours": lambda: ewald.periodic_mobility(pos, box, tol=tol) @ f}
            xi, rc, kc = ewald.ewald_parameters(box, tol)
            n_k = 4.0 / 3.0 * math.pi * (kc * side / (2 * math.pi)) ** 3
            if n * (n - 1) / 2 * n_k * 8 * 2 < 4e8:  # bytes of its pair x k temporaries
                fns["numpy"] = lambda: periodic_mobility_numpy(pos, box, tol=tol) @ f
            else:
                case["numpy"] = {"skipped": "its pair x k-vector temporaries would exceed 400 MB"}
            if pp is not None:
                case["pystokes"], fn = _pystokes_case(pp, pos, side, f, v_ref, tol)
                if fn is not None:
                    fns["pystokes"] = fn
            else:
                case["pystokes"] = {"skipped": error}
            for name, fn in fns.items():
                v = fn()
                case.setdefault(name, {})["max_abs_err"] = float(np.max(np.abs(v - v_ref)))
            times = interleaved_seconds(fns, reps)
            for name, ts in times.items():
                case[name]["seconds"] = float(np.median(ts))
                if name != "ours":
                    case[name]["ratio"] = float(np.median(np.array(ts) / np.array(times["ours"])))
            out["cases"].append(case)
            log(f"  peers N={n} L={side:g} tol={tol:g}: ours {1e3 * case['ours']['seconds']:.2f} "
                 f"ms, numpy {case['numpy'].get('ratio', float('nan')):.1f}x, pystokes "
                 f"{case['pystokes'].get('ratio', float('nan')):.1f}x")
    return out

def _pystokes_case(pp, pos, side, f, v_ref, tol):
    """Cheapest (Nb, Nm) of pystokes' periodic sum reaching ``tol``; (info, fn or None).

    Cost grows with Nb^3 (real-space image boxes) and Nm^3 (Fourier
    modes); for each Nb the modes are raised until the error is within
    ``tol`` or stops falling (then the real-space sum limits it).
    """
    n = len(pos)
    r = np.ascontiguousarray(pos.T.ravel())          # pystokes: [x..., y..., z...]
    fp = np.ascontiguousarray(f.reshape(n, 3).T.ravel())
    rbm = pp.Rbm(radius=1.0, particles=n, viscosity=1.0 / (6.0 * np.pi), boxSize=side)

    def run(nb, nm):
        v = np.zeros(3 * n)
        rbm.mobilityTT(v, r, fp, nb, nm)
        return v.reshape(3, n).T.ravel()

    scan = []
    chosen = None
    for nb in (1, 2, 3, 4):
        prev = math.inf
        for nm in range(2, 26, 2):
            err = float(np.max(np.abs(run(nb, nm) - v_ref)))
            scan.append({"Nb": nb, "Nm": nm, "max_abs_err": err})
            if err <= tol:
                # (2 Nb + 1)^3 image boxes plus Nm^3 modes per pair
                work = (2 * nb + 1) ** 3 + nm ** 3
                if chosen is None or work < chosen["terms_per_pair"]:
                    chosen = {"Nb": nb, "Nm": nm, "terms_per_pair": work}
                break  # more modes at this Nb only cost more
            if err > 0.5 * prev:
                break  # the real-space sum (Nb) limits the error now
            prev = err
    res = {"scan": scan}
    if chosen is None:
        best = min(scan, key=lambda d: d["max_abs_err"])
        res["skipped"] = (f"no Nb <= 4, Nm <= 24 reached the tolerance; best error "
                          f"{best['max_abs_err']:.1e} at Nb={best['Nb']}, Nm={best['Nm']}")
        return res, None
    res.update(chosen)
    return res, (lambda: run(chosen["Nb"], chosen["Nm"]))


def plot_peers(res, path):
    """Draw chart 4 from :func:`chart_peers`'s result ``res`` into the PNG ``path``."""
    fig = new_figure((12.0, 5.6))
    ax = fig.subplots()
    cases = res["cases"]
    labels = [f"N={c['n']}, L={c['side']:g}, tol {c['tol']:g}\n"
              f"this code: {1e3 * c['ours']['seconds']:.2f} ms" for c in cases]
    x = np.arange(len(cases))
    w = 0.38
    for j, (key, col) in enumerate((("numpy", "tab:blue"), ("pystokes", "tab:orange"))):
        vals = [c[key].get("ratio", np.nan) for c in cases]
        bars = ax.bar(x + (j - 0.5) * w, np.nan_to_num(vals, nan=0.0), w, color=col,
                      label={"numpy": "plain numpy (periodic_mobility_numpy)",
                             "pystokes": "pystokes.periodic.Rbm.mobilityTT"}[key])
        for b, v, c in zip(bars, vals, cases):
            if np.isfinite(v):
                extra = (f"\nNb={c[key]['Nb']}, Nm={c[key]['Nm']}" if key == "pystokes" else "")
                ax.annotate(f"{v:.1f}x{extra}", (b.get_x() + b.get_width() / 2, v),
                            ha="center", va="bottom", fontsize=8)
            else:
                ax.annotate("n/a", (b.get_x() + b.get_width() / 2, 1.0), ha="center",
                            va="bottom", fontsize=8)
    ax.axhline(1.0, color="black", lw=1)
    ax.set_yscale("log")
    top = max([c[k].get("ratio", 1.0) for c in cases for k in ("numpy", "pystokes")] + [1.0])
    ax.set_ylim(0.5, 8.0 * top)
    ax.set_xticks(x)
    ax.set_xticklabels(labels)
    ax.set_ylabel("wall time of M F, relative to this code (sim.ewald, numba)")
    ax.set_title("Peers: periodic RPY mobility product M F in a cubic cell, same configuration "
                 "and accuracy, one thread\nratio = peer time / this code's time (median of "
                 "interleaved repeats)", fontsize=10)
    ps = res["pystokes"]
    if ps.get("error"):
        ax.text(0.01, 0.97, f"pystokes unavailable: {ps['error']}", transform=ax.transAxes,
                fontsize=8, va="top")
    else:
        ax.text(0.01, 0.97, f"pystokes {ps['version']}", transform=ax.transAxes, fontsize=8,
                va="top")
    ax.legend(fontsize=9, loc="upper right", ncol=2)
    ax.grid(True, axis="y", alpha=0.3)
    return save_figure(fig, path)
