"""``granviz analyze``: Table II numbers (V_c, V-bar, f_c/f0, f_s/f0, alpha) of a run file.

The paper's spectrum uses the last 16384 samples. A shorter run is analysed
over the largest power of two of samples it has (at least
:data:`MIN_SAMPLES`), and the output says so: f0 = 1/(n_last dt_sample) is
then larger than the paper's, so f_c/f0 and f_s/f0 are not comparable with
Table II, while V_c, V-bar and alpha are. V_c, V-bar and the spectrum are
all taken over the same final ``n_last`` samples.
"""

from __future__ import annotations

import json
import math


from granviz.analysis.spectra import N_LAST
from granviz.checks import json_safe
from granviz.cli.args import CommandError

HELP = "print V_c, V-bar, f_c/f0, f_s/f0 and alpha of a run file"

#: Fewest samples analysed (a shorter run is an error).
MIN_SAMPLES = 64


def add_arguments(p):
    p.add_argument("file", metavar="FILE.h5", help="run file written by `granviz run`")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--n-last", type=int, default=None, metavar="N",
                   help=f"samples used (even; default {N_LAST}, or the largest power of two "
                        "available in a shorter run)")
    p.add_argument("--window", default="triangular",
                   choices=("triangular", "parzen-cubic", "bartlett-nr2", "hann", "none"),
                   help="data window (default: the NR 1st ed. triangular 'Parzen' window)")
    p.add_argument("--segments", type=int, default=4,
                   help="segments for the error of alpha (default 4)")


def choose_n_last(n_samples, requested=None):
    """Samples to analyse: ``requested``, else 16384, else the largest power of two.

    Returns
    -------
    n_last : int
    note : str
        Empty, or a sentence saying that fewer than 16384 samples were used.
    """
    if requested is not None:
        if requested > n_samples:
            raise CommandError(f"--n-last {requested} but the file holds {n_samples} samples")
        if requested < 4 or requested % 2:
            raise CommandError(f"--n-last must be even and >= 4, got {requested}")
        return requested, ("" if requested == N_LAST else
                           f"spectrum over the last {requested} samples (--n-last), "
                           f"not the paper's {N_LAST}")
    if n_samples >= N_LAST:
        return N_LAST, ""
    if n_samples < MIN_SAMPLES:
        raise CommandError(f"the run has only {n_samples} samples; analysis needs at least "
                           f"{MIN_SAMPLES} (the paper uses {N_LAST})")
    n = 1 << (int(n_samples).bit_length() - 1)
    return n, (f"only {n_samples} samples (< {N_LAST}): spectrum, V_c and V-bar over the "
               f"last {n} (largest power of two); f0 and f/f0 are not the paper's")


def analyze_file(path, n_last=None, window="triangular", n_segments=4):
    """Table II numbers of one run file.

    Parameters
    ----------
    path : str or os.PathLike
    n_last : int, optional
        Samples used; default as :func:`choose_n_last`.
    window : str
        Data window (see :func:`granviz.analysis.spectra.window`).
    n_segments : int
        Segments for the error of alpha.

    Returns
    -------
    dict
        ``file``, ``n_samples``, ``n_last``, ``dt_sample``, ``f0``, ``V_c``,
        ``V_bar``, ``f_c_over_f0``, ``f_s_over_f0``, ``alpha``,
        ``alpha_err``, ``fit_range_over_f0``, ``window``, ``note``,
        ``params``, ``contacts`` and ``overlap``
        (:attr:`granviz.runs.runfile.RunFile.overlap_diagnostics`); floats
        are plain (NaN where undefined).
    """
    from granviz.runs.runfile import open_run
    from granviz.analysis.spectra import analyze_series

    with open_run(path) as rf:
        params = rf.params
        sm = rf.sampling
        n_samples = rf.n_samples
        n, note = choose_n_last(n_samples, n_last)
        slab = rf.slab_density[-n:]
        kymo = rf.kymograph[rf.kymograph_slice(-n, None)]  # the record's rows
        v_bar = rf.v_bar[-n:]
        dt_s = rf.dt_sample
        kymo_dt = rf.kymograph_dt
        contacts = rf.contact_diagnostics
        overlap = rf.overlap_diagnostics
    lz = float(params.box[2])
    # The V-bar series is already -<v_z> over the spheres, sampled every
    # dt_sample; as a (T, 1) array of "z velocities" -v_bar its mean is V-bar.
    try:
        res = analyze_series(slab, kymo, -v_bar[:, None], lz, dt_s,
                             slab_height=lz / int(sm["n_slabs"]), n_last=n, window=window,
                             n_segments=n_segments, kymo_input="kymograph", kymo_dt=kymo_dt)
    except ValueError as exc:
        raise CommandError(f"{path}: cannot analyse: {exc}") from None
    notes = [s for s in (note, res.get("note", "")) if s]
    return {
        "file": str(path), "n_samples": int(n_samples), "n_last": int(res["n_last"]),
        "dt_sample": float(dt_s), "f0": float(res["f0"]),
        "V_c": float(res["V_c"]), "V_bar": float(res["V_bar"]),
        "f_c_over_f0": float(res["f_c_over_f0"]), "f_s_over_f0": float(res["f_s_over_f0"]),
        "alpha": float(res["alpha"]), "alpha_err": float(res["alpha_err"]),
        "fit_range_over_f0": [float(x) for x in res["fit_range_over_f0"]],
        "window": window, "note": "; ".join(notes), "params": params.to_dict(),
        "contacts": contacts, "overlap": overlap,
    }


def _fmt(x, spec):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def main(args):
    from granviz.runs.runfile import RunFileError

    try:
        r = analyze_file(args.file, n_last=args.n_last, window=args.window,
                         n_segments=args.segments)
    except RunFileError as exc:
        raise CommandError(str(exc)) from None
    if args.json:
        print(json.dumps(json_safe(r), allow_nan=False))
        return 0
    p = r["params"]
    print(f"{r['file']}: St' = {p['st']:g}, N = {p['n']}, hydro = {p['hydro']}, "
          f"contact = {p['contact']}, {r['n_samples']} samples every {r['dt_sample']:g} a/U0")
    if r["note"]:
        print(f"note: {r['note']}")
    lo, hi = r["fit_range_over_f0"]
    print(f"  V_c     = {_fmt(r['V_c'], '.4f')} U0")
    print(f"  V-bar   = {_fmt(r['V_bar'], '.4f')} U0")
    print(f"  f_c/f0  = {_fmt(r['f_c_over_f0'], '.3g')}")
    print(f"  f_s/f0  = {_fmt(r['f_s_over_f0'], '.3g')}")
    print(f"  alpha   = {_fmt(r['alpha'], '.3f')} +- {_fmt(r['alpha_err'], '.3f')}"
          f"   (fit over f/f0 = {_fmt(lo, '.3g')} .. {_fmt(hi, '.3g')}, "
          f"{r['n_last']} samples, f0 = {r['f0']:.4g} U0/a, window {r['window']})")
    c = r["contacts"]
    print(f"  contacts: event cap hit in {c['n_event_cap_hits']} steps, {c['n_rest_events']} "
          f"came to rest, kinetic energy removed by resting {c['rest_energy_removed']:.4g} U0^2")
    o = r["overlap"]
    if p["contact"] == "paper":
        print(f"  overlaps: deepest {o['max']:.3g} a, median {o['median']:.3g} a over "
              f"{o['n']} overlapping pair-steps (paper stepping: overlap allowed)")
    else:
        print(f"  overlaps: deepest {o['max']:.3g} a found by the end-of-step check")
    return 0
