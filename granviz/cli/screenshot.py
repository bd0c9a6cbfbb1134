"""``granviz screenshot``: a PNG of the three panels (kymograph, particles, spectrum)."""

from __future__ import annotations

import math

from granviz.cli.args import CommandError

HELP = "write a PNG of the three panels (kymograph, particles, spectrum)"


def add_arguments(p):
    import sim

    src = p.add_mutually_exclusive_group()
    src.add_argument("--preset", choices=list(sim.PRESETS), metavar="NAME",
                     help="simulate a preset: paper run a-e of Table I (default b), or a "
                          "long pipe (" + ", ".join(k for k, v in sim.PRESETS.items()
                                                      if "box" in v) + ")")
    src.add_argument("--run", metavar="FILE.h5", help="show this run file instead")
    p.add_argument("--t-end", type=float, metavar="T",
                   help="simulated time to show, a/U0 (new run: default 300; "
                        "--run: default the whole file)")
    p.add_argument("--hydro", choices=None, metavar="LEVEL",
                   help="hydrodynamic level of a new run (default: the simulation's; "
                        "with --browser the dashboard's, auto)")
    p.add_argument("--st", type=float, help="St' of a new run (overrides the preset)")
    p.add_argument("--n", type=int, help="N of a new run (overrides the preset)")
    p.add_argument("--seed", type=int, help="seed of a new run")
    p.add_argument("--color-by", choices=("speed", "density"), default="speed",
                   help="colour of the spheres (default speed)")
    p.add_argument("--out", metavar="SHOT.png", required=True, help="PNG file to write")
    p.add_argument("--browser", action="store_true",
                   help="screenshot the served live dashboard in headless Chromium "
                        "instead of drawing the panels with matplotlib")
    p.add_argument("--size", type=int, nargs=2, default=(1280, 800), metavar=("W", "H"),
                   help="browser viewport with --browser (default 1280 800)")
    p.add_argument("--timeout", type=float, default=600.0, metavar="S",
                   help="with --browser: most seconds to wait for T (default 600)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _params(args):
    import sim
    from sim import SimParams

    if args.hydro is not None and args.hydro not in sim.HYDRO_LEVELS:
        raise CommandError(f"--hydro must be one of {', '.join(sim.HYDRO_LEVELS)}, "
                           f"got {args.hydro!r}")
    over = {"st": args.st, "n": args.n, "hydro": args.hydro, "seed": args.seed}
    try:
        return SimParams.preset(args.preset or "b", **{k: v for k, v in over.items()
                                                        if v is not None})
    except ValueError as exc:
        raise CommandError(str(exc)) from None


def main(args):
    from granviz.cli.browser import browser_screenshot
    from granviz.render import screenshot
    from granviz.runs.runfile import RunFileError

    t_end = args.t_end
    if t_end is not None and not (math.isfinite(t_end) and t_end > 0):
        raise CommandError(f"--t-end must be a positive time, got {t_end}")
    if args.run is not None and any(getattr(args, k) is not None
                                    for k in ("hydro", "st", "n", "seed")):
        raise CommandError("--hydro, --st, --n, --seed describe a new run; "
                           "they make no sense with --run")
    try:
        if args.browser:
            if args.run is not None:
                out = browser_screenshot(
                    args.out, run=args.run, t_end=t_end, width=args.size[0],
                    height=args.size[1], timeout=args.timeout,
                    query={"color": args.color_by})
            else:
                _params(args)  # checks the options
                # the dashboard as served: the preset (its cell too) and only the
                # options given over it; the rest are the dashboard's defaults
                # (its hydrodynamics menu starts at "auto")
                q = {"preset": args.preset or "b", "st": args.st, "n": args.n,
                     "hydro": args.hydro, "seed": args.seed, "color": args.color_by}
                out = browser_screenshot(
                    args.out, query=q, t_end=300.0 if t_end is None else t_end,
                    width=args.size[0], height=args.size[1], timeout=args.timeout)
        elif args.run is not None:
            out = screenshot.three_panel_png(args.out, run=args.run, t_end=t_end,
                                             color_by=args.color_by)
        else:
            out = screenshot.three_panel_png(
                args.out, params=_params(args), t_end=300.0 if t_end is None else t_end,
                color_by=args.color_by, progress=not args.no_progress)
    except (RunFileError, ValueError, RuntimeError, OSError) as exc:
        raise CommandError(str(exc)) from None
    print(f"wrote {out}")
    return 0
