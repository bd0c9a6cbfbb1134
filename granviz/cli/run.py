"""``granviz run``: one simulation into an HDF5 (H5MD) run file."""

from __future__ import annotations

import math

from granviz.cli.args import CommandError, number

HELP = "run one simulation and write an HDF5 (H5MD) run file"

_SIM_OPTIONS = ("preset", "st", "n", "box", "hydro", "wall", "seed", "dt", "restitution",
                "rest_speed", "rest_overlap", "contact")


def add_arguments(p):
    p.add_argument("--preset", choices="abcde",
                   help="paper run of Table I: a St'=0, b St'=10, c St'=100 (N=30), "
                        "d St'=10 N=15, e St'=inf")
    p.add_argument("--st", type=number, help="effective Stokes number St' (>= 0, or inf)")
    p.add_argument("--n", type=int, help="number of spheres")
    p.add_argument("--box", type=float, nargs=3, metavar=("LX", "LY", "LZ"),
                   help="cell sides in sphere radii (default 6 2 80)")
    p.add_argument("--hydro", choices=("none", "rpy", "sd"),
                   help="hydrodynamic level (default sd)")
    p.add_argument("--wall", action="store_true", default=None,
                   help="add a column of fixed touching spheres along z")
    p.add_argument("--seed", type=int, help="seed of the random initial placement")
    p.add_argument("--dt", type=float,
                   help="time step in a/U0; must divide the sampling interval (default 0.05)")
    p.add_argument("--restitution", choices=("elastic", "wet"),
                   help="contact rule at St' > 0: elastic (the paper's, default) or wet, "
                        "e = exp(-35 / (St' u_n))")
    p.add_argument("--rest-speed", type=float, metavar="U",
                   help="resting threshold in U0 (0 is off; default SimParams.rest_speed)")
    p.add_argument("--rest-overlap", type=float, metavar="H",
                   help="overlap in a a resting contact may make before it is projected "
                        "(0: at once; default SimParams.rest_overlap)")
    p.add_argument("--contact", choices=("exact", "paper"),
                   help="contact stepping: exact (event-driven, overlap only within "
                        "--rest-overlap; default) or paper "
                        "(the author's code: overlap allowed, velocity-only impulses)")
    p.add_argument("--t-end", type=float, metavar="T",
                   help="end time in a/U0 (with --resume: default the file's)")
    p.add_argument("--out", metavar="FILE.h5", help="run file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--resume", metavar="FILE.h5",
                   help="continue a stopped or killed run in FILE.h5 from its last checkpoint")
    p.add_argument("--sample-dt", type=float, default=0.3, metavar="DT",
                   help="sampling interval of slab density and kymograph, a/U0 (default 0.3)")
    p.add_argument("--position-every", type=float, default=1.5, metavar="DT",
                   help="interval of stored positions/velocities, a/U0 (default 1.5)")
    p.add_argument("--flush-every", type=float, default=300.0, metavar="DT",
                   help="simulated time between flushes and checkpoints, a/U0 (default 300)")
    p.add_argument("--flush-seconds", type=float, default=60.0, metavar="S",
                   help="also flush after this much wall time (default 60 s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _params(args):
    from sim import SimParams
    over = {"st": args.st, "n": args.n, "hydro": args.hydro, "wall": args.wall,
            "seed": args.seed, "dt": args.dt, "restitution": args.restitution,
            "rest_speed": args.rest_speed, "rest_overlap": args.rest_overlap,
            "contact": args.contact,
            "box": None if args.box is None else tuple(args.box)}
    over = {k: v for k, v in over.items() if v is not None}
    try:
        if args.preset:
            return SimParams.preset(args.preset, **over)
        return SimParams(**over)
    except ValueError as exc:
        raise CommandError(str(exc)) from None


def main(args):
    from granviz.runs.runfile import RunFileError
    from granviz.runs.runner import run_to_file

    if args.resume:
        given = [o for o in _SIM_OPTIONS if getattr(args, o) is not None]
        if given:
            raise CommandError(
                "--resume continues with the parameters stored in the file; drop "
                + ", ".join("--" + o for o in given))
        if args.out is not None and args.out != args.resume:
            raise CommandError("--resume writes into its own file; drop --out or make it equal")
        if args.force:
            raise CommandError("--force makes no sense with --resume")
        params, out = None, args.resume
    else:
        if args.out is None:
            raise CommandError("--out FILE.h5 is required")
        if args.t_end is None:
            raise CommandError("--t-end T is required")
        params, out = _params(args), args.out
    try:
        res = run_to_file(params, args.t_end, out, position_every=args.position_every,
                          sample_dt=args.sample_dt, flush_every=args.flush_every,
                          flush_seconds=args.flush_seconds, resume=bool(args.resume),
                          force=args.force, progress=not args.no_progress)
    except (RunFileError, ValueError) as exc:
        raise CommandError(str(exc)) from None

    p = res.params
    vbar = "n/a" if math.isnan(res.v_bar) else f"{res.v_bar:.4f} U0"
    how = f"resumed at t = {res.resumed_from:g}, " if res.resumed_from is not None else ""
    print(f"{res.path}: {how}t = {res.t:g} a/U0, {res.steps_this_call} steps this call "
          f"({res.steps} in all, dt = {p.dt:g}), {res.n_samples} samples, "
          f"{res.n_frames} frames")
    print(f"  St' = {p.st:g}, N = {p.n}, box = {' x '.join(f'{b:g}' for b in p.box)}, "
          f"hydro = {p.hydro}, wall = {p.wall}, seed = {p.seed}, contact = {p.contact}")
    print(f"  collisions {res.n_collisions}, V-bar (mean over t > 0) {vbar}, "
          f"wall time {res.wall_time:.1f} s")
    if p.contact == "paper":
        print(f"  overlaps: deepest {res.max_overlap:.3g} a, median {res.overlap_median:.3g} a "
              "(overlapping pair-steps)")
    if res.interrupted:
        print(f"  interrupted: the file holds the run up to t = {res.t:g}; continue with "
              f"`granviz run --resume {res.path}`")
        return 130
    return 0
