"""``granviz sweep``: a St' x N grid of runs on Dask distributed.

Each (St', N, seed) is one task and one run file in ``--out``; finished
files are skipped, partial ones resumed, lost workers' tasks retried (see
:mod:`granviz.studies.sweep`). Writes ``summary.json``, ``summary.md`` and
``phase_diagram.png`` to ``--out``; with ``--assets DIR`` also
``phase_diagram.png`` and ``phase_diagram.json`` to DIR (the repository's
``assets``: the dashboard's phase-diagram panel shows that JSON).  Run again
on a finished ``--out``, every run is skipped and only analysed.
"""

from __future__ import annotations

import math
import os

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
    p.add_argument("--assets", metavar="DIR", default=None,
                   help="also write phase_diagram.png and phase_diagram.json to DIR "
                        "(e.g. the repository's assets, which granviz serve shows)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(args):
    from granviz.runs.runfile import RunFileError
    from granviz.studies.sweep import run_sweep, summary_markdown

    if args.scheduler is not None and args.workers is not None:
        raise CommandError("--workers sizes the LocalCluster; it makes no sense with --scheduler")
    if args.t_end is not None and not (math.isfinite(args.t_end) and args.t_end > 0):
        raise CommandError(f"--t-end must be a positive time, got {args.t_end:g}")
    if args.assets is not None and os.path.exists(args.assets) \
            and not os.path.isdir(args.assets):
        # known before hours of runs, not after them
        raise CommandError(f"--assets {args.assets} is not a directory")
    try:
        s = run_sweep(args.out, args.st, args.n, seeds=args.seeds, t_end=args.t_end,
                      scheduler=args.scheduler, n_workers=args.workers, hydro=args.hydro,
                      dt=args.dt, retries=args.retries, n_last=args.n_last,
                      progress=not args.no_progress, assets=args.assets)
    except (ValueError, RunFileError) as exc:
        raise CommandError(str(exc)) from None
    except OSError as exc:
        raise CommandError(f"cannot write the summary: {exc}") from None
    print(summary_markdown(s))
    paths = s["paths"]
    extra = "".join(f", {paths[k]}" for k in ("assets_png", "assets_json") if k in paths)
    print(f"scheduler {s['scheduler']}; wrote {paths['json']}, {paths['md']}, "
          f"{paths['png']}{extra}")
    return 1 if s["failed"] else 0
