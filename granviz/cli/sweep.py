"""``granviz sweep``: a St' x N grid of runs on Dask distributed.

Each (St', N, seed) is one task and one run file in ``--out``; finished
files are skipped, partial ones resumed, lost workers' tasks retried (see
:mod:`granviz.studies.sweep`). Writes ``summary.json``, ``summary.md`` and
``phase_diagram.png`` to ``--out``.
"""

from __future__ import annotations

import math

from granviz.cli.args import CommandError, positive_int, st_value

HELP = "run a St' x N grid on Dask distributed"


def add_arguments(p):
    from granviz.paper.table1 import DEFAULT_T_END
    p.add_argument("--st", type=st_value, nargs="+", required=True, metavar="ST",
                   help="effective Stokes numbers St' of the grid (e.g. 0 1 10 100; inf allowed)")
    p.add_argument("--n", type=positive_int, nargs="+", required=True, metavar="N",
                   help="numbers of spheres in the 6 x 2 x 80 cell (e.g. 15 30 45)")
    p.add_argument("--seeds", type=positive_int, default=3, metavar="K", help="seeds per point (default 3)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="directory for run files and summary (shared by all workers)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="address of a running Dask scheduler (default: start a LocalCluster "
                        "of one single-threaded worker process per core)")
    p.add_argument("--workers", type=positive_int, default=None, metavar="W",
                   help="workers of the default LocalCluster (default: number of cores)")
    p.add_argument("--t-end", type=float, default=None, metavar="T",
                   help=f"run length in a/U0 (default {DEFAULT_T_END:g}, as reproduce)")
    p.add_argument("--hydro", choices=("none", "rpy", "sd"), default="sd",
                   help="hydrodynamic level (default sd)")
    p.add_argument("--dt", type=float, default=None, help="time step in a/U0 (divides 0.3)")
    p.add_argument("--retries", type=int, default=3,
                   help="extra attempts of a run after an error or lost workers (default 3)")
    p.add_argument("--n-last", type=int, default=None, metavar="N",
                   help="samples of each spectrum (default 16384 or the largest power of two)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args):
    from granviz.runs.runfile import RunFileError
    from granviz.studies.sweep import run_sweep, summary_markdown

    if args.scheduler is not None and args.workers is not None:
        raise CommandError("--workers sizes the LocalCluster; it makes no sense with --scheduler")
    if args.t_end is not None and not (math.isfinite(args.t_end) and args.t_end > 0):
        raise CommandError(f"--t-end must be a positive time, got {args.t_end:g}")
    try:
        s = run_sweep(args.out, args.st, args.n, seeds=args.seeds, t_end=args.t_end,
                      scheduler=args.scheduler, n_workers=args.workers, hydro=args.hydro,
                      dt=args.dt, retries=args.retries, n_last=args.n_last,
                      progress=not args.no_progress)
    except (ValueError, RunFileError) as exc:
        raise CommandError(str(exc)) from None
    print(summary_markdown(s))
    print(f"scheduler {s['scheduler']}; wrote {s['paths']['json']}, {s['paths']['md']}, "
          f"{s['paths']['png']}")
    return 1 if s["failed"] else 0
