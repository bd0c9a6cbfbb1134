"""``granviz bench``: benchmarks that print figures (never timed tests).

``granviz bench core`` - speed of the simulation core:
microseconds per step for none / rpy / sd at N = 30 split into parts, the
plain numpy way as a ratio, compile time, and simulated time per
wall-second of paper run (b); ``--dt-check`` adds V-bar against dt.

``granviz bench --out DIR`` (or ``bench charts --out DIR``) - speed against
accuracy charts, written as PNG + JSON.

``granviz bench pipe [--out DIR]`` - the O(N) pipe path against the dense
path for pipes of 80 to 10240 a (:mod:`granviz.bench.pipe`).

``granviz bench collisions`` - dense runs timed in windows of 300 a/U0
(:mod:`granviz.bench.collisions`); ``granviz bench plug`` - the resting
solver timed from saved plug states (:mod:`granviz.bench.plug`).
"""

from __future__ import annotations

import json
import sys

from granviz.cli.args import CommandError

HELP = "benchmarks: speed of the core, speed against accuracy"


def add_arguments(p):
    p.add_argument("what", nargs="?", choices=["core", "charts", "pipe", "collisions", "plug"],
                   default=None,
                   help="core: speed of the simulation core; charts: speed-accuracy charts "
                        "(the default when --out is given); pipe: long pipes, pipe path "
                        "against dense (--out defaults to assets/bench); collisions: wall "
                        "time, collisions and resting contacts per a/U0 of dense runs; plug: "
                        "the resting solver timed from saved plug states")
    p.add_argument("--out", help="directory for the charts (PNG + JSON)")
    p.add_argument("--json", action="store_true", help="print the core figures as JSON")
    p.add_argument("--repeats", type=int, default=5, help="repeats for medians (default 5)")
    p.add_argument("--dt", type=float, default=None,
                   help="time step for the run-(b) rate (default: SimParams default)")
    p.add_argument("--dt-check", action="store_true",
                   help="also measure V-bar of run (b) against dt (takes minutes)")
    p.add_argument("--no-compile", action="store_true", help="skip the compile-time subprocesses")
    p.add_argument("--quick", action="store_true", help="fewer repeats and shorter runs")
    p.add_argument("--rest-speed", type=float, default=None,
                   help="bench collisions: resting threshold of the rows (default SimParams')")
    p.add_argument("--rest-overlap", type=float, default=None,
                   help="bench collisions: overlap of a deferred rest in a (default SimParams'); "
                        "bench plug: time only this one (default 0 and SimParams')")
    p.add_argument("--seeds", type=int, default=1,
                   help="bench collisions: seeds of the dense-cluster rows (default 1)")
    p.add_argument("--states", default=None,
                   help="bench plug: the saved states (default assets/bench/plug_states.npz)")
    p.add_argument("--steps", type=int, default=60,
                   help="bench plug: steps timed from each state (default 60)")
    p.add_argument("--make-states", action="store_true",
                   help="bench plug: first run the N = 120 pipe and save its states to --states")


def _core(args):
    from sim import SimParams

    from granviz.bench import core as bc

    reps = 2 if args.quick else max(1, args.repeats)
    steps = 100 if args.quick else 400
    dt = args.dt if args.dt is not None else SimParams().dt
    res = {"n": 30, "box": [6.0, 2.0, 80.0], "repeats": reps}
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))
    if not args.no_compile:
        log("measuring compile time (fresh numba cache in subprocesses) ...")
        res["compile"] = bc.compile_time()
    res["per_step_us"] = {}
    for hydro in ("none", "rpy", "sd"):
        log(f"timing steps, hydro={hydro} ...")
        res["per_step_us"][hydro] = bc.step_breakdown(hydro, steps=steps, repeats=reps)
    res["plain"] = {}
    for hydro in ("rpy", "sd"):
        log(f"timing the plain numpy way, hydro={hydro} ...")
        res["plain"][hydro] = bc.plain_ratio(hydro, repeats=1 if args.quick else 3)
    log(f"rate of paper run (b) at dt = {dt} ...")
    res["run_b"] = {"dt": dt, "a_per_wall_s": bc.sim_rate("b", dt=dt,
                                                          t_run=50.0 if args.quick else 200.0)}
    if args.dt_check:
        log("V-bar of run (b) against dt (4 seeds per dt) ...")
        res["dt_check"] = bc.dt_convergence(progress=lambda dt, s, v: log(f"  dt={dt} seed={s} V-bar={v:.4f}"))
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print("granviz bench core: N = 30 in 6 x 2 x 80, medians of", reps, "repeats")
    print("us per step: 'total' is the compiled path (one call for all steps, no GIL);")
    print("'profiled' steps part by part from Python with the parts timed (same numbers)")
    print(f"{'hydro':6s} {'total us':>9s} {'profiled':>9s} {'mobility':>9s} {'lubric.':>9s} "
          f"{'solve':>9s} {'collis.':>9s}")
    for hydro, r in res["per_step_us"].items():
        print(f"{hydro:6s} {r['total']:9.1f} {r['profiled']:9.1f} {r['mobility']:9.1f} "
              f"{r['lubrication']:9.1f} {r['solve']:9.1f} {r['collisions']:9.1f}")
    for hydro, r in res["plain"].items():
        print(f"plain numpy way, {hydro}: {r['plain_us']:.0f} us per terminal-velocity solve, "
              f"fast path {r['fast_us']:.1f} us: ratio {r['ratio']:.0f}x "
              f"(max |dv| {r['max_abs_diff']:.1e})")
    print(f"paper run (b) at dt = {dt}: {res['run_b']['a_per_wall_s']:.0f} a/U0 per wall-second")
    if "compile" in res:
        c = res["compile"]
        first = ", ".join(f"{h} {c['cold'][h + '_first_steps_s']:.1f} s"
                          for h in ("none", "rpy", "sd"))
        print(f"first run (cold numba cache): {c['cold']['total_s']:.1f} s in all "
              f"(first steps: {first}; the stepping kernel compiles with the first "
              f"level); later runs (warm cache): {c['warm']['total_s']:.1f} s")
    if "dt_check" in res:
        for r in res["dt_check"]:
            print(f"dt {r['dt']:g} -> {r['dt_half']:g}: V-bar {r['vbar']:.4f} -> {r['vbar_half']:.4f}, "
                  f"change {100 * r['rel_change']:+.2f}% +- {100 * r['rel_change_err']:.2f}%")
    return 0


def _plug(args):
    from granviz.bench import plug

    path = args.states or plug.DEFAULT_STATES
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731
    steps, repeats = (5, 1) if args.quick else (args.steps, args.repeats)
    try:
        if steps < 1 or repeats < 1:
            raise ValueError(f"--steps and --repeats must be >= 1, got {steps} and {repeats}")
        if args.make_states:
            log(f"running the N = 120 pipe to t = {plug.DEFAULT_TIMES[-1]:g} ...")
            plug.make_states(path, log=log)
        plug.load_states(path)  # a bad file: one line, before anything is timed
        print(f"granviz bench plug: {steps} steps from each state of {path}, median of "
              f"{repeats}, one core")
        rows = plug.time_states(path, steps, repeats, log=print, rest_overlaps=(
            None if args.rest_overlap is None else (args.rest_overlap,)))
    except ValueError as exc:  # e.g. states of another state version
        raise CommandError(str(exc)) from None
    if args.json:
        print(json.dumps(rows))
    return 0


def main(args):
    what = args.what or ("charts" if args.out else None)
    if what is None:
        raise CommandError("say what to benchmark: 'granviz bench core' or 'granviz bench --out DIR'")
    if what == "core":
        return _core(args)
    if what == "pipe":
        from granviz.bench.pipe import main_pipe
        return main_pipe(args)
    if what == "plug":
        return _plug(args)
    if what == "collisions":  # granviz.bench.collisions: prints the table, writes JSON
        from granviz.bench.collisions import out_path, rows, run
        try:  # bad --seeds, --rest-speed, --rest-overlap or --out: one line, at once
            rows(args.quick, args.rest_speed, args.seeds, args.rest_overlap)
            out = out_path(args.out or "assets/bench/collisions.json")
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        run(out, quick=args.quick,
            log=lambda *a: print(*a, file=sys.stderr, flush=True), rest_speed=args.rest_speed,
            seeds=args.seeds, rest_overlap=args.rest_overlap)
        return 0
    if not args.out:
        raise CommandError("'granviz bench charts' needs --out DIR")
    try:
        from granviz.bench.charts import run_charts
    except ImportError as exc:  # pragma: no cover - until the charts module exists
        raise CommandError(f"the speed-accuracy charts are not available: {exc}") from None
    return run_charts(args.out, quick=args.quick, repeats=args.repeats)
