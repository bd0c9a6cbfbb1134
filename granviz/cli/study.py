"""``granviz study pipe-length``: the pipe-length study on Dask distributed.

Each (St', Lz, seed) is one task and one run file in ``--out``; finished
files are skipped, partial ones resumed, lost workers' tasks retried (see
:mod:`granviz.studies.pipe_length`). Writes ``pipe_length.json``,
``pipe_length.md`` and the figures ``pipe_length_*.png`` to ``--out``.
``--plan`` runs nothing: it prints the planned runs (record lengths, storage
intervals, projected file sizes, estimated wall time) and writes them to
``pipe_length_plan.json``/``.md`` in ``--out``.
"""

from __future__ import annotations

from granviz.cli.args import CommandError, positive_float, positive_int, st_value

HELP = "studies on Dask: pipe-length (does the spectrum's knee move as 1/Lz?)"

STUDIES = ("pipe-length",)


def add_arguments(p):
    from granviz.studies.pipe_length import DEFAULT_LENGTHS, DEFAULT_ST, T_SKIP
    p.add_argument("study", choices=STUDIES, help="which study")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="directory for run files and results (shared by all workers)")
    p.add_argument("--lengths", type=positive_float, nargs="+", default=list(DEFAULT_LENGTHS),
                   metavar="LZ", help="pipe lengths in a, multiples of 8 (default "
                                      + " ".join(f"{v:g}" for v in DEFAULT_LENGTHS) + ")")
    p.add_argument("--st", type=st_value, nargs="+", default=list(DEFAULT_ST), metavar="ST",
                   help="St' values (default 10 100)")
    p.add_argument("--seeds", type=positive_int, default=3, metavar="K",
                   help="seeds per point (default 3)")
    p.add_argument("--f0-factor", type=positive_float, default=4.0, metavar="F",
                   help="record long enough that f0 <= f_c / F (default 4)")
    p.add_argument("--f0-target", type=positive_float, default=8.0, metavar="F",
                   help="a longer record, f0 <= f_c / F, for the cells the time budget still "
                        "allows, cheapest first (default 8; equal to --f0-factor for none)")
    p.add_argument("--t-record", type=positive_float, default=None, metavar="T",
                   help="fixed record length in a/U0 for every run (instead of --f0-factor)")
    p.add_argument("--t-skip", type=float, default=T_SKIP, metavar="T",
                   help=f"transient left out of the analysis, a/U0 (default {T_SKIP:g})")
    p.add_argument("--accuracy", type=positive_float, default=0.05, metavar="E",
                   help="hydro settings: the cheapest measured `auto` fidelity within E on "
                        "V-bar (default 0.05; see README 'Speed against accuracy')")
    p.add_argument("--hydro", choices=("none", "rpy", "sd"), default=None,
                   help="a hydrodynamic level instead of --accuracy (with --dt, --r-lub, "
                        "--hydro-every)")
    p.add_argument("--dt", type=positive_float, default=None, help="time step, a/U0 (divides 0.3)")
    p.add_argument("--r-lub", type=positive_float, default=None, help="lubrication cut-off, a")
    p.add_argument("--hydro-every", type=positive_int, default=None,
                   help="terminal velocities refreshed every K steps")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="address of a running Dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=positive_int, default=2, metavar="W",
                   help="workers of the default LocalCluster (default 2)")
    p.add_argument("--retries", type=int, default=3,
                   help="extra attempts of a run after an error or lost workers (default 3)")
    p.add_argument("--budget", type=positive_float, default=1.0, metavar="GB",
                   help="largest run file in GB (1e9 bytes; default 1): sets the kymograph "
                        "and frame intervals; a run over it is refused")
    p.add_argument("--hours", type=positive_float, default=1.0, metavar="H",
                   help="wall-time budget of the whole study on --workers: the costliest "
                        "(St', Lz) are left out until the projected time fits, and listed "
                        "(default 1)")
    p.add_argument("--no-time-budget", action="store_true",
                   help="run every (St', Lz), whatever its projected time")
    p.add_argument("--plan", action="store_true",
                   help="run nothing: print the planned runs, their record lengths, storage "
                        "intervals, projected file sizes and estimated wall time")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: analyse the finished run files in --out (each with at "
                        "least the record of --f0-factor, also of cells --hours leaves out), "
                        "list the missing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def hydro_settings(args):
    """(overrides, label, accuracy note) of the hydro options."""
    manual = {k: v for k, v in (("hydro", args.hydro), ("dt", args.dt), ("r_lub", args.r_lub),
                                ("hydro_every", args.hydro_every)) if v is not None}
    if args.hydro is None and manual:
        raise CommandError("--dt, --r-lub and --hydro-every need --hydro (else --accuracy "
                           "chooses them)")
    if manual:
        label = " ".join(f"{k}={v:g}" if not isinstance(v, str) else v
                         for k, v in manual.items())
        return manual, label, "Hydro settings given by hand; their V-bar error is not measured here."
    from granviz.fidelity import choose_settings
    try:
        c = choose_settings(accuracy=args.accuracy)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    note = (f"Hydro settings: `auto` fidelity at accuracy {args.accuracy:g} ({c.label}): "
            f"{c.explanation}. Measured on run (b) at Lz = 80 against the reference "
            "(sd, direct Ewald, r_lub = 10, dt = 0.05); the paper presets (r_lub = 4, dt = 0.1) "
            "are themselves 3.6 % off on V-bar.")
    return dict(c.overrides), c.label, note


def main(args):
    import math

    from granviz.runs.runfile import RunFileError
    from granviz.studies.pipe_length import (
        pipe_length_markdown,
        pipe_length_plan,
        plan_markdown,
        report_finished,
        run_pipe_length,
    )

    if args.scheduler is not None and args.workers != 2:
        raise CommandError("--workers sizes the LocalCluster; it makes no sense with --scheduler")
    if not (math.isfinite(args.t_skip) and args.t_skip >= 0):
        raise CommandError(f"--t-skip must be a time >= 0, got {args.t_skip:g}")
    if args.plan and args.report_only:
        raise CommandError("--plan and --report-only exclude each other")
    over, label, note = hydro_settings(args)
    budget = args.budget * 1e9
    hours = None if args.no_time_budget else args.hours
    try:
        if args.plan:
            import json
            import os

            from granviz.checks import json_safe
            from granviz.studies.tasks import atomic_write
            plan = pipe_length_plan(args.out, lengths=args.lengths, st_values=args.st,
                                    seeds=args.seeds, overrides=over, f0_factor=args.f0_factor,
                                    t_record=args.t_record, t_skip=args.t_skip,
                                    budget_bytes=budget, n_workers=args.workers,
                                    hours=hours, f0_target=args.f0_target)
            plan["settings"]["hydro_label"] = label
            md = plan_markdown(plan)
            print(md, end="")
            os.makedirs(args.out, exist_ok=True)
            paths = [os.path.join(args.out, "pipe_length_plan." + e) for e in ("json", "md")]
            atomic_write(paths[0], json.dumps(json_safe(plan), indent=1, allow_nan=False))
            atomic_write(paths[1], md)
            print("wrote " + ", ".join(paths))
            return 0
        if args.report_only:
            s = report_finished(args.out, lengths=args.lengths, st_values=args.st,
                                seeds=args.seeds, overrides=over, hydro_label=label,
                                accuracy_note=note, f0_factor=args.f0_factor,
                                t_record=args.t_record, t_skip=args.t_skip,
                                budget_bytes=budget, hours=hours, n_workers=args.workers,
                                f0_target=args.f0_target)
            print(pipe_length_markdown(s))
            print("wrote " + ", ".join(s["paths"].values()))
            return 0
        s = run_pipe_length(args.out, lengths=args.lengths, st_values=args.st,
                            seeds=args.seeds, overrides=over, hydro_label=label,
                            accuracy_note=note, f0_factor=args.f0_factor,
                            t_record=args.t_record, t_skip=args.t_skip,
                            scheduler=args.scheduler, n_workers=args.workers,
                            retries=args.retries, progress=not args.no_progress,
                            budget_bytes=budget, hours=hours, f0_target=args.f0_target)
    except (ValueError, RunFileError) as exc:
        raise CommandError(str(exc)) from None
    print(pipe_length_markdown(s))
    print(f"scheduler {s['scheduler']}; wrote " + ", ".join(s["paths"].values()))
    return 1 if s["failed"] else 0
