"""``granviz reproduce``: Table I runs (a)-(e), several seeds, Table II and Figs. 1-2.

Runs the paper's runs in parallel, each seed into its own run file in
``--out`` (finished files are skipped and interrupted ones resumed, so the
command can be stopped and restarted at any time), then writes
``report.html`` (self-contained) and ``table2.json`` there and prints the
table. See :mod:`granviz.paper.reproduce` for the run length and error bars.
With ``--claims`` it also runs and measures the paper's claims beyond Table
II (:func:`granviz.paper.claims.run_claims`, resumable in the same way) and
adds their section to the report.
"""

from __future__ import annotations

import os
import shlex

from granviz.cli.args import CommandError, positive_float, positive_int

HELP = "reproduce Table II of Ichiki (1995) with error bars"


def add_arguments(p):
    from granviz.paper.table1 import DEFAULT_T_END
    p.add_argument("--out", required=True, metavar="DIR",
                   help="directory for the run files, report.html and table2.json")
    p.add_argument("--seeds", type=positive_int, default=3, metavar="K",
                   help="seeds per run, for the error bars (default 3)")
    p.add_argument("--t-end", type=positive_float, default=None, metavar="T",
                   help=f"run length in a/U0 (default {DEFAULT_T_END:g}: a measured transient "
                        "allowance plus 16384 samples of 0.3, at least the 6000 of Fig. 1)")
    p.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1),
                   metavar="W", help="parallel processes (default: 2, or fewer cores)")
    p.add_argument("--hydro", choices=("none", "rpy", "sd"), default="sd",
                   help="hydrodynamic level (default sd, the paper's)")
    p.add_argument("--dt", type=positive_float, default=None,
                   help="time step in a/U0; must divide 0.3 (default: SimParams' default)")
    p.add_argument("--rest-speed", type=float, default=None, metavar="U",
                   help="resting threshold in U0 (0 is off; default SimParams.rest_speed)")
    p.add_argument("--rest-overlap", type=float, default=None, metavar="H",
                   help="overlap in a a resting contact may make before it is projected "
                        "(0: at once; default SimParams.rest_overlap)")
    p.add_argument("--runs", default="a,b,c,d,e", metavar="a,b,...",
                   help="paper runs to do (default a,b,c,d,e)")
    p.add_argument("--n-last", type=int, default=None, metavar="N",
                   help="samples of the spectrum (default 16384; a shorter run uses the "
                        "largest power of two it holds and is flagged as not the paper's)")
    p.add_argument("--claims", nargs="?", const="all", default=None, metavar="ID,...",
                   help="also measure the paper's claims beyond Table II (all, or the ids "
                        "given; all adds runs at St' = 30, 300, 1000 and a wall run); writes "
                        "claims.json, claims.md and a Claims section in report.html (needs "
                        "--seeds >= 3)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def display_command(args):
    """The command line that gives these results, as quoted in ``table2.md``.

    Only the options that change the results are written, each only when it
    differs from its default (``--seeds`` always, since it sets the error
    bars); ``--out`` is shown as ``DIR``, never this machine's path, and
    ``--workers`` and ``--no-progress`` are left out.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options of ``granviz reproduce``.

    Returns
    -------
    str
    """
    words = ["granviz", "reproduce", "--out", "DIR", "--seeds", str(args.seeds)]
    if args.t_end is not None:
        words += ["--t-end", format(args.t_end, "g")]
    if args.hydro != "sd":
        words += ["--hydro", args.hydro]
    if args.dt is not None:
        words += ["--dt", format(args.dt, "g")]
    if args.rest_speed is not None:
        words += ["--rest-speed", format(args.rest_speed, "g")]
    if getattr(args, "rest_overlap", None) is not None:
        words += ["--rest-overlap", format(args.rest_overlap, "g")]
    if args.runs.replace(" ", "") != "a,b,c,d,e":
        words += ["--runs", args.runs]
    if args.n_last is not None:
        words += ["--n-last", str(args.n_last)]
    claims = getattr(args, "claims", None)
    if claims is not None:
        words += ["--claims"] + ([] if claims == "all" else [claims])
    return " ".join(shlex.quote(w) for w in words)


def main(args):
    from granviz.paper.report import table2_markdown
    from granviz.paper.reproduce import reproduce
    from granviz.runs.runfile import RunFileError

    claim_ids = None
    if args.claims is not None:
        if args.seeds < 3:
            raise CommandError(f"--claims needs --seeds >= 3 (errors over seeds), "
                               f"got {args.seeds}")
        from granviz.paper.claims import CLAIM_RUNS
        if args.claims != "all":
            claim_ids = [c for c in args.claims.replace(",", " ").split() if c]
            bad = [c for c in claim_ids if c not in CLAIM_RUNS]
            if bad or not claim_ids:
                raise CommandError(f"--claims must name claims among {', '.join(CLAIM_RUNS)}, "
                                   f"got {args.claims!r}")
    try:
        out = reproduce(args.out, runs=args.runs, seeds=args.seeds, t_end=args.t_end,
                        workers=args.workers, hydro=args.hydro, dt=args.dt,
                        n_last=args.n_last, progress=not args.no_progress,
                        commands=[display_command(args)], rest_speed=args.rest_speed,
                        rest_overlap=args.rest_overlap)
    except (ValueError, RunFileError) as exc:
        raise CommandError(str(exc)) from None
    print(table2_markdown(out["table"]))
    print(f"wrote {out['report']} and {out['table_path']}")
    if args.claims is not None:
        from granviz.paper.claims import run_claims
        from granviz.paper.report import insert_section
        try:
            cl = run_claims(args.out, seeds=args.seeds, t_end=args.t_end, workers=args.workers,
                            hydro=args.hydro, dt=args.dt, progress=not args.no_progress,
                            commands=[display_command(args)], claims=claim_ids)
        except (ValueError, RunFileError) as exc:
            raise CommandError(str(exc)) from None
        insert_section(out["report"], cl["html"])
        for r in cl["records"]:
            print(f"{r.id}: {r.verdict}")
        print(f"wrote {cl['paths']['json']} and {cl['paths']['md']}; Claims in {out['report']}")
    return 0
