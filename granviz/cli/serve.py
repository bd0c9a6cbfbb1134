"""``granviz serve``: the live dashboard on this machine (Panel server)."""

from __future__ import annotations

from granviz.cli.args import CommandError

HELP = "serve the live dashboard on this machine"


def add_arguments(p):
    p.add_argument("--port", type=int, default=5006, help="TCP port (default 5006)")
    p.add_argument("--address", default="127.0.0.1",
                   help="interface to listen on (default 127.0.0.1, this machine only; "
                        "0.0.0.0 opts in to every interface: then anyone reaching the "
                        "port can run simulations and read and write run files in "
                        "--run-dir)")
    p.add_argument("--max-sims", type=int, default=None, metavar="K",
                   help="most simulations running at once, one per browser tab "
                        "(default: the number of CPU cores)")
    p.add_argument("--allow-websocket-origin", action="append", default=None,
                   metavar="HOST[:PORT]",
                   help="also accept browsers that reach the server under this name "
                        "(repeatable; needed with --address other than 127.0.0.1)")
    p.add_argument("--run-dir", metavar="DIR", default=None,
                   help="directory the dashboard saves run files to and opens them from "
                        "(default: the current directory; paths leading out are refused)")
    p.add_argument("--history", type=int, default=None, metavar="SAMPLES",
                   help="samples of its run a tab keeps in memory, one per 0.3 a/U0 "
                        "(default 131072 = 2**17: 39 000 a/U0, ~100 MB; older ones are "
                        "dropped, and a save then says so)")
    p.add_argument("--phase-diagram", metavar="FILE", default=None,
                   help="sweep summary (summary.json of granviz sweep) for the dashboard's "
                        "phase-diagram panel (default: the repository's "
                        "assets/phase_diagram.json, if any)")
    p.add_argument("--show", action="store_true", help="open a browser tab")


def main(args):
    import os

    # (granviz.cli has already limited BLAS to one thread: one simulation
    # per core is what --max-sims counts on)
    if not 0 < args.port < 65536:
        raise CommandError(f"--port must lie in 1..65535, got {args.port}")
    if args.max_sims is not None and args.max_sims < 1:
        raise CommandError(f"--max-sims must be >= 1, got {args.max_sims}")
    if args.history is not None and args.history < 1024:
        raise CommandError(f"--history must be >= 1024 samples (a spectrum needs a few "
                           f"hundred), got {args.history}")
    from app.server import serve
    from app.session import default_max_sims

    if args.run_dir is not None and not os.path.isdir(args.run_dir):
        raise CommandError(f"--run-dir {args.run_dir} is not a directory")
    if args.phase_diagram is not None:
        from granviz.studies.sweep import load_summary
        try:
            load_summary(args.phase_diagram)
        except ValueError as exc:
            raise CommandError(f"--phase-diagram: {exc}") from None
    k = args.max_sims or default_max_sims()
    print(f"granviz dashboard: http://{args.address}:{args.port}/  "
          f"(at most {k} simulation{'s' if k > 1 else ''} at once; Ctrl-C stops)", flush=True)
    try:
        serve(port=args.port, address=args.address, max_sims=k, show=args.show,
              websocket_origin=args.allow_websocket_origin, run_dir=args.run_dir,
              history=args.history, phase_diagram=args.phase_diagram, threaded=False,
              verbose=False)
    except OSError as exc:
        raise CommandError(f"cannot listen on {args.address}:{args.port}: {exc}") from None
    return 0
