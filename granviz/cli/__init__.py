"""The ``granviz`` command: one sub-command per module.

Each sub-command lives in its own module ``granviz.cli.<name>`` that defines
``HELP`` (one line), ``add_arguments(parser)`` and ``main(args) -> int``.
Modules are imported only when their command runs, so ``granviz --help``
stays fast and a broken optional dependency only breaks its own command.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from granviz.cli.args import CommandError

__all__ = ["main", "build_parser", "CommandError", "COMMANDS"]

COMMANDS = {
    "run": "run one simulation and write an HDF5 (H5MD) run file",
    "analyze": "print V_c, V-bar, f_c/f0, f_s/f0 and alpha of a run file",
    "reproduce": "reproduce Table II of Ichiki (1995) with error bars",
    "serve": "serve the live dashboard on this machine",
    "screenshot": "write a PNG of the three panels (kymograph, particles, spectrum)",
    "bench": "benchmarks: speed of the core, speed against accuracy",
    "sweep": "run a St' x N grid on Dask distributed",
    "study": "studies on Dask: pipe-length (does the spectrum's knee move as 1/Lz?)",
}


def build_parser(only=None):
    parser = argparse.ArgumentParser(
        prog="granviz",
        description="Hydrodynamic density waves in granular pipe flow (Ichiki 1995).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_ in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if only is None or name == only:
            mod = importlib.import_module(f"granviz.cli.{name}")
            mod.add_arguments(p)
            p.set_defaults(_module=mod)
    return parser


def limit_blas_threads():
    """One BLAS/OpenMP thread for this process and the ones it starts.

    The dense matrices are small (60 x 60 at N = 30), where threads only
    add overhead and contention (the README, "Speed", gives the measured
    cost of two threads). The
    environment variables reach worker processes (reproduce, sweep, Dask);
    threadpoolctl covers libraries this process has already loaded. A user
    who sets the variables keeps them.
    """
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a dependency, see pyproject.toml
        return
    threadpool_limits(limits=int(os.environ["OPENBLAS_NUM_THREADS"]))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    limit_blas_threads()
    only = next((a for a in argv if not a.startswith("-")), None)
    if only not in COMMANDS:
        only = "__none__"
    parser = build_parser(only=only)
    args = parser.parse_args(argv)
    if getattr(args, "_module", None) is None:
        parser.print_help()
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    try:
        return int(args._module.main(args) or 0)
    except CommandError as exc:
        print(f"granviz {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"granviz {args.command}: interrupted", file=sys.stderr)
        return 130

