"""Parameter sweeps over St' x N on Dask distributed.

Every (St', N, seed) is one task on the cluster and one run file
``<out>/st<St'>_n<N>_<hydro>_dt<dt>_seed<seed>.h5``.  A task brings its file to
completion with :func:`granviz.runs.campaign.ensure_run` (written as
``<file>.part`` and renamed when complete, so a file without ``.part`` is
always a finished run; an existing complete file is skipped; a partial file
is resumed from its last checkpoint, bitwise the uninterrupted trajectory),
then analyses it (:func:`granviz.paper.table2.analyze_run`: V_c, V-bar,
alpha, f_c, f_s over the spectral record; and
:func:`granviz.runs.measures.measure_run` over the same window: the
largest cluster's fraction of the spheres) and returns plain numbers.

A summary (``summary.json``, schema ``granviz.sweep``) holds every run's
numbers and the cells' means +- standard errors over seeds; version 2 added
``largest_cluster_fraction``.  :func:`load_summary` reads every version (a
quantity an older summary lacks reads as NaN and is drawn and written as
"n/a"); :func:`write_phase_diagram_assets` puts ``phase_diagram.png`` and
``phase_diagram.json`` into a directory such as the repository's
``assets`` (``granviz sweep ... --assets DIR``), where ``granviz serve``
finds the diagram for the dashboard's phase-diagram panel.

Worker loss.  When a worker process dies mid-task, Dask's scheduler
reschedules the task on another worker (up to
``distributed.scheduler.allowed-failures`` times, then it raises
:class:`distributed.KilledWorker`); :func:`run_sweep` resubmits a task
that failed that way up to ``retries`` more times, and passes
``retries`` to ``Client.submit`` for exceptions raised by the task.  Because
finished runs live on disk, not in worker memory, a lost result costs
only its analysis: the rerun finds the complete file and skips the
simulation.  A lock file (``fcntl.flock``, released by the kernel when
its holder dies) keeps two tasks from writing one file.

The output directory must be visible to every worker under the same
path (one machine, or a shared file system), and every worker needs
granviz installed.
"""

from __future__ import annotations

import math
import os
import time as _time

import numpy as np

from granviz.checks import json_safe
from granviz.paper.table1 import DEFAULT_T_END
from granviz.paper.table2 import seed_stat
from granviz.runs.campaign import RunSpec
from granviz.studies.tasks import (
    FileLock,
    atomic_write,
    default_cluster_size,
    run_tasks,
)

__all__ = ["sweep_specs", "run_sweep", "summarize_sweep", "summary_markdown",
           "phase_diagram_figure", "default_cluster_size", "load_summary",
           "normalize_summary", "write_phase_diagram_assets", "CELL_QUANTITIES",
           "SCHEMA", "SCHEMA_VERSION", "PHASE_QUANTITIES"]

#: Quantities of a sweep cell, per seed and as mean +- standard error:
#: V_c, V_bar (U0), their ratio, alpha, f_c / f0, f_s / f0 (Table II's), and
#: the largest cluster's fraction of the N spheres (1, mean over frames).
CELL_QUANTITIES = ("V_c", "V_bar", "V_c_over_V_bar", "alpha", "f_c_over_f0", "f_s_over_f0",
                   "largest_cluster_fraction")

#: ``schema`` of a sweep summary.
SCHEMA = "granviz.sweep"
#: Version of that schema written now (2: ``largest_cluster_fraction``
#: added; version 1 summaries are read with it NaN).
SCHEMA_VERSION = 2

#: The phase diagram's maps: quantity -> (title, colour map, colour limits or
#: None for the values' own range), in the order drawn.  The fraction is
#: drawn on 0..1 so that diagrams of two sweeps compare.
PHASE_QUANTITIES = {
    "alpha": (r"$\alpha$ (slope of S(f))", "viridis", None),
    "V_c_over_V_bar": (r"$V_c / \bar V$", "magma", None),
    "largest_cluster_fraction": ("largest-cluster fraction", "cividis", (0.0, 1.0)),
}


def _st_tag(st):
    return "inf" if math.isinf(st) else f"{st:g}"


def sweep_specs(out_dir, st_values, n_values, seeds=3, hydro="sd", dt=None, first_seed=0):
    """The runs of a St' x N x seed grid.

    Parameters
    ----------
    out_dir : str or os.PathLike
    st_values : sequence of float
        Effective Stokes numbers St' (>= 0, ``inf`` allowed).
    n_values : sequence of int
        Numbers of spheres per cell (6 x 2 x 80).
    seeds : int
        Seeds per grid point (``first_seed ..``).
    hydro : {"none", "rpy", "sd"}
    dt : float, optional
        Time step, a/U0 (must divide 0.3).

    Returns
    -------
    list of RunSpec
        Label ``st<St'>_n<N>``.
    """
    from sim import SimParams

    st_values = [float(s) for s in st_values]
    n_values = [int(n) for n in n_values]
    if not st_values:
        raise ValueError("st_values must hold at least one St'")
    if not n_values:
        raise ValueError("n_values must hold at least one N")
    if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or seeds < 1:
        raise ValueError(f"seeds must be a positive integer, got {seeds!r}")
    if len(set(st_values)) != len(st_values) or len(set(n_values)) != len(n_values):
        raise ValueError("st_values and n_values must not repeat a value")
    over = {"hydro": hydro}
    if dt is not None:
        over["dt"] = dt
    out_dir = os.fspath(out_dir)
    specs = []
    for st in st_values:
        for n in n_values:
            for seed in range(int(first_seed), int(first_seed) + int(seeds)):
                params = SimParams(st=st, n=n, seed=seed, **over)
                label = f"st{_st_tag(st)}_n{n}"
                path = os.path.join(out_dir,
                                    f"{label}_{params.hydro}_dt{params.dt:g}_seed{seed}.h5")
                specs.append(RunSpec(label, seed, params, path))
    return specs


def _sweep_task(label, seed, params, t_end, path, n_last):
    """One grid point and seed: run (or skip, or resume) and analyse; plain numbers out.

    Parameters
    ----------
    label : str
        ``st<St'>_n<N>``.
    seed : int
    params : sim.SimParams
    t_end : float
        Run length, a/U0.
    path : str
        The run file.
    n_last : int or None
        Samples of the spectral record (:func:`granviz.paper.table2.analyze_run`).

    Returns
    -------
    dict
        The run's identity and status, and the :data:`CELL_QUANTITIES`
        (NaN where not measurable, with a ``note``).  V_c, V_bar, alpha,
        f_c / f0 and f_s / f0 come from :func:`granviz.paper.table2.analyze_run`
        over the spectral record (the last ``n_last`` samples up to
        ``t_end``); ``largest_cluster_fraction`` from
        :func:`granviz.runs.measures.measure_run` over the same window: its
        particle frames from ``t_spectrum_start`` (stored as
        ``cluster_t_start``, a/U0) to ``t_end``, so the transient is left out
        by the same rule (at the default run length the record starts at
        3005.1 a/U0, just after :data:`granviz.paper.table1.TRANSIENT_ALLOWANCE`).
    """
    from granviz.paper.table2 import analyze_run
    from granviz.runs.campaign import ensure_run
    from granviz.runs.measures import measure_run

    try:
        from distributed import get_worker
        worker = get_worker().address
    except (ImportError, ValueError):
        worker = None
    with FileLock(os.fspath(path) + ".lock"):
        res = ensure_run(params, t_end, path)
    out = {"label": label, "seed": int(seed), "st": params.st, "n": params.n,
           "hydro": params.hydro, "file": os.path.basename(path), "status": res["status"],
           "resumed_from": res["resumed_from"], "wall_time": res["wall_time"],
           "worker": worker, "worker_pid": res["worker_pid"], "t_end": res["t"]}
    if res["status"] == "interrupted":
        raise RuntimeError(f"{path}: run interrupted at t = {res['t']:g}")
    try:
        a = analyze_run(path, t_end=t_end, n_last=n_last)
    except ValueError as exc:
        out.update({q: math.nan for q in CELL_QUANTITIES}, note=f"not analysed: {exc}",
                   n_last=None, alpha_err=math.nan)
        return out
    vc, vb = a["V_c"], a["V_bar"]
    out.update(V_c=vc, V_bar=vb, V_c_over_V_bar=vc / vb if vb else math.nan,
               alpha=a["alpha"], alpha_err=a["alpha_err"], f_c_over_f0=a["f_c_over_f0"],
               f_s_over_f0=a["f_s_over_f0"], n_last=a["n_last"], note=a["note"],
               transient=a["transient"], cluster_t_start=a["t_spectrum_start"])
    try:
        m = measure_run(path, t_start=a["t_spectrum_start"], t_end=t_end)
        out["largest_cluster_fraction"] = m["largest_cluster_fraction"]
        out["cluster_frames"] = m["n_frames"]
    except ValueError as exc:
        out["largest_cluster_fraction"] = math.nan
        out["cluster_frames"] = 0
        out["note"] = "; ".join(x for x in (out["note"], f"no cluster fraction: {exc}") if x)
    return out


def _task_key(spec):
    return f"granviz-sweep-{spec.label}-seed{spec.seed}-{os.path.basename(spec.path)}"


def run_sweep(out_dir, st_values, n_values, seeds=3, t_end=None, scheduler=None,
              n_workers=None, hydro="sd", dt=None, retries=3, n_last=None, progress=True,
              on_submit=None, assets=None):
    """Run a St' x N grid on Dask distributed and write its summary.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Directory of the run files and of ``summary.json``, ``summary.md``
        and ``phase_diagram.png`` (created if missing).
    st_values, n_values, seeds, hydro, dt
        As in :func:`sweep_specs`.
    t_end : float, optional
        Run length, a/U0 (default :data:`granviz.paper.table1.DEFAULT_T_END`).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:port``).  Default:
        start a LocalCluster of ``n_workers`` single-threaded worker
        processes and close it at the end.
    n_workers : int, optional
        Size of that LocalCluster (default :func:`default_cluster_size`).
    retries : int
        Extra attempts per task after an exception or a KilledWorker.
    n_last : int, optional
        Spectral record (default 16384, or the largest power of two a run holds).
    progress : bool
        tqdm bar over finished runs, on stderr.
    on_submit : callable, optional
        ``on_submit(client, futures)`` once all tasks are submitted (tests use it
        to kill a worker mid-sweep).
    assets : str or os.PathLike, optional
        Also write ``phase_diagram.png`` and ``phase_diagram.json`` there
        (:func:`write_phase_diagram_assets`), e.g. the repository's ``assets``.

    Returns
    -------
    dict
        The summary (as written to ``summary.json``, before :func:`json_safe`),
        with ``scheduler`` (address used) and ``paths`` (``json``, ``md``,
        ``png``, and ``assets_png``, ``assets_json`` with ``assets``).
    """
    import json

    t_end = DEFAULT_T_END if t_end is None else float(t_end)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be a positive time, got {t_end!r}")
    if isinstance(retries, bool) or not isinstance(retries, (int, np.integer)) or retries < 0:
        raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
    specs = sweep_specs(out_dir, st_values, n_values, seeds=seeds, hydro=hydro, dt=dt)
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)

    wall0 = _time.perf_counter()
    by_key = {_task_key(s): s for s in specs}
    done = run_tasks({k: (_sweep_task, (s.label, s.seed, s.params, t_end, s.path, n_last))
                      for k, s in by_key.items()}, scheduler=scheduler, n_workers=n_workers,
                     retries=retries, progress=progress, on_submit=on_submit)
    results, failed, attempts = done["results"], done["failed"], done["attempts"]
    address, workers_seen = done["scheduler"], done["workers"]

    runs = [results[k] for k in by_key if k in results]
    summary = summarize_sweep(runs, st_values=[s.params.st for s in specs],
                              n_values=[s.params.n for s in specs])
    summary["settings"] = {"t_end": t_end, "hydro": specs[0].params.hydro,
                           "dt": specs[0].params.dt, "box": list(specs[0].params.box),
                           "seeds": int(seeds), "retries": int(retries),
                           "n_last": next((r["n_last"] for r in runs if r.get("n_last")), None),
                           "alpha": "per seed: mean over 4 segments of its record, fitted "
                                    "between its own f_c and f_s; cell: mean +- standard "
                                    "error over seeds",
                           "largest_cluster_fraction": "per seed: mean over the particle "
                                    "frames of the spectral record's window (gaps < 0.2 a "
                                    "link); cell: mean +- standard error over seeds",
                           "wall_time_s": _time.perf_counter() - wall0}
    summary["scheduler"] = address
    summary["workers"] = workers_seen
    summary["failed"] = failed
    summary["attempts"] = {os.path.basename(by_key[k].path): a for k, a in attempts.items()}
    paths = {"json": os.path.join(out_dir, "summary.json"),
             "md": os.path.join(out_dir, "summary.md"),
             "png": os.path.join(out_dir, "phase_diagram.png")}
    atomic_write(paths["json"], json.dumps(json_safe(summary), indent=1, allow_nan=False))
    atomic_write(paths["md"], summary_markdown(summary))
    from granviz.render.figures import fig_to_png_bytes
    atomic_write(paths["png"], fig_to_png_bytes(phase_diagram_figure(summary)), binary=True)
    if assets is not None:
        written = write_phase_diagram_assets(summary, assets)
        paths.update(assets_png=written["png"], assets_json=written["json"])
    summary["paths"] = paths
    return summary


def summarize_sweep(runs, st_values=None, n_values=None):
    """Group per-run results into St' x N cells, mean +- standard error over seeds.

    Parameters
    ----------
    runs : list of dict
        Task results (``st``, ``n``, ``seed`` and the :data:`CELL_QUANTITIES`;
        a quantity a run lacks, as in runs of older sweeps, or holds as None
        counts as NaN: left out of the mean).
    st_values, n_values : sequence, optional
        Grid axes (default: those found in ``runs``); sorted, ``inf`` last.

    Returns
    -------
    dict
        ``schema``, ``st_values``, ``n_values``, ``runs``, ``cells`` (list of
        dicts ``st``, ``n``, ``n_seeds`` and a :func:`granviz.paper.table2.seed_stat`
        dict per quantity).
    """
    st_axis = sorted(set(float(s) for s in (st_values if st_values is not None
                                            else [r["st"] for r in runs])))
    n_axis = sorted(set(int(n) for n in (n_values if n_values is not None
                                         else [r["n"] for r in runs])))
    cells = []
    for st in st_axis:
        for n in n_axis:
            rs = sorted((r for r in runs if float(r["st"]) == st and int(r["n"]) == n),
                        key=lambda r: r["seed"])
            cell = {"st": st, "n": n, "n_seeds": len(rs), "seeds": [r["seed"] for r in rs]}
            for q in CELL_QUANTITIES:
                cell[q] = seed_stat([r.get(q, math.nan) for r in rs], "seeds")
            cells.append(cell)
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "st_values": st_axis,
            "n_values": n_axis, "runs": list(runs), "cells": cells}


def _num(x):
    """A summary's number as float: None (JSON's NaN) and unreadable values -> NaN."""
    if x is None:
        return math.nan
    if isinstance(x, str):
        x = x.strip().lower()
        return math.inf if x in ("inf", "+inf") else -math.inf if x == "-inf" else math.nan
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def _empty_stat():
    return {"mean": math.nan, "err": math.nan, "values": [], "n": 0, "method": "seeds"}


def normalize_summary(summary):
    """A sweep summary of any schema version, with numbers as floats and every quantity.

    Parameters
    ----------
    summary : dict
        From :func:`summarize_sweep`, :func:`run_sweep` or a ``summary.json``
        (where NaN is None and inf is "inf").

    Returns
    -------
    dict
        A copy: ``st_values`` (float, inf last), ``n_values`` (int), and
        ``cells`` whose ``st`` (float), ``n`` (int), ``n_seeds`` and one
        :func:`granviz.paper.table2.seed_stat` dict per
        :data:`CELL_QUANTITIES` with float ``mean`` and ``err``; a quantity
        the summary does not hold (``largest_cluster_fraction`` before
        schema version 2) is NaN with no values.  Other keys are kept.

    Raises
    ------
    ValueError
        Not a ``granviz.sweep`` summary, a newer schema version, a missing
        key, or a cell off the grid.
    """
    if not isinstance(summary, dict):
        raise ValueError(f"a sweep summary must be a dict, got {type(summary).__name__}")
    if summary.get("schema") != SCHEMA:
        raise ValueError(f"not a sweep summary: schema {summary.get('schema')!r}, "
                         f"expected {SCHEMA!r}")
    ver = summary.get("schema_version")
    if isinstance(ver, bool) or not isinstance(ver, int) or not 1 <= ver <= SCHEMA_VERSION:
        raise ValueError(f"sweep summary schema_version {ver!r} is not one of "
                         f"1..{SCHEMA_VERSION} (a newer granviz wrote it?)")
    for key in ("st_values", "n_values", "cells"):
        if not isinstance(summary.get(key), list):
            raise ValueError(f"sweep summary has no list {key!r}")
    out = dict(summary)
    out["st_values"] = sorted(_num(s) for s in summary["st_values"])
    try:
        out["n_values"] = sorted(int(n) for n in summary["n_values"])
    except (TypeError, ValueError):
        raise ValueError(f"sweep summary n_values must be integers, got "
                         f"{summary['n_values']!r}") from None
    if any(math.isnan(s) for s in out["st_values"]):
        raise ValueError(f"sweep summary st_values must be numbers, got "
                         f"{summary['st_values']!r}")
    cells = []
    for c in summary["cells"]:
        try:
            st, n = _num(c["st"]), int(c["n"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"sweep summary cell without St' and N: {c!r}") from None
        if st not in out["st_values"] or n not in out["n_values"]:
            raise ValueError(f"sweep summary cell St' = {st:g}, N = {n} is off its grid")
        cell = dict(c, st=st, n=n, n_seeds=int(c.get("n_seeds") or 0))
        for q in CELL_QUANTITIES:
            stat = c.get(q)
            if isinstance(stat, dict):
                cell[q] = dict(stat, mean=_num(stat.get("mean")), err=_num(stat.get("err")))
            else:
                cell[q] = _empty_stat()
        cells.append(cell)
    out["cells"] = cells
    return out


def load_summary(path):
    """Read a sweep summary (any schema version) from a JSON file or a sweep directory.

    Parameters
    ----------
    path : str or os.PathLike
        ``summary.json`` / ``phase_diagram.json``, or a directory holding
        ``summary.json``.

    Returns
    -------
    dict
        :func:`normalize_summary` of the file.

    Raises
    ------
    ValueError
        The file is missing, not JSON or not a sweep summary (the message
        names the file).
    """
    import json

    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, "summary.json")
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except OSError as exc:
        raise ValueError(f"cannot read the sweep summary {path}: {exc.strerror or exc}") \
            from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not JSON: {exc}") from None
    try:
        return normalize_summary(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def write_phase_diagram_assets(source, out_dir):
    """Write ``phase_diagram.png`` and ``phase_diagram.json`` of a sweep into ``out_dir``.

    Both are made in memory first and each file is then replaced atomically
    (:func:`granviz.studies.tasks.atomic_write`: a reader never sees part of
    one), the PNG first, so a new JSON always has its new PNG beside it.  On
    bad input nothing is written.

    Parameters
    ----------
    source : dict or str or os.PathLike
        A summary (:func:`run_sweep`, :func:`summarize_sweep`), its
        ``summary.json``, or the finished sweep's directory.
    out_dir : str or os.PathLike
        Target directory (created if missing), e.g. the repository's ``assets``.

    Returns
    -------
    dict
        ``png``, ``json``: the paths written.

    Raises
    ------
    ValueError
        ``source`` is no readable sweep summary.
    OSError
        A file cannot be written (the temporary file is removed).
    """
    import json

    from granviz.render.figures import fig_to_png_bytes

    summary = (normalize_summary(source) if isinstance(source, dict)
               else load_summary(source))
    summary.pop("paths", None)  # this machine's files, not part of the result
    png = fig_to_png_bytes(phase_diagram_figure(summary))
    text = json.dumps(json_safe(summary), indent=1, allow_nan=False)
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    paths = {"png": os.path.join(out_dir, "phase_diagram.png"),
             "json": os.path.join(out_dir, "phase_diagram.json")}
    atomic_write(paths["png"], png, binary=True)
    atomic_write(paths["json"], text)
    return paths


def summary_markdown(summary):
    """The cells of a sweep summary as a Markdown table.

    Parameters
    ----------
    summary : dict
        Any schema version (:func:`normalize_summary`); a quantity it lacks
        shows as "n/a".

    Returns
    -------
    str
        A heading line, the table (St', N, seeds, V_c, V-bar, V_c / V-bar,
        alpha, largest-cluster fraction: mean ± standard error over seeds)
        and the failed runs, if any.
    """
    from granviz.paper.report import format_value
    summary = normalize_summary(summary)
    cols = ["St'", "N", "seeds", "V_c (U0)", "V-bar (U0)", "V_c / V-bar", "alpha",
            "largest cluster"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for c in summary["cells"]:
        st = c["st"]
        lines.append("| " + " | ".join([
            _st_tag(st), str(c["n"]),
            str(c["n_seeds"]), format_value(c["V_c"]["mean"], c["V_c"]["err"]),
            format_value(c["V_bar"]["mean"], c["V_bar"]["err"]),
            format_value(c["V_c_over_V_bar"]["mean"], c["V_c_over_V_bar"]["err"], ".2f"),
            format_value(c["alpha"]["mean"], c["alpha"]["err"], ".2f"),
            format_value(c["largest_cluster_fraction"]["mean"],
                         c["largest_cluster_fraction"]["err"], ".2f")]) + " |")
    s = summary.get("settings", {})
    head = (f"Sweep over St' x N (hydro {s.get('hydro', '?')}, t_end {s.get('t_end', '?')} a/U0, "
            f"{s.get('seeds', '?')} seed(s) per point; mean ± standard error over seeds; "
            f"largest cluster: its fraction of the N spheres).\n\n")
    tail = ""
    if summary.get("failed"):
        failed = summary["failed"].items()
        tail = "\nFailed runs: " + "; ".join(f"{k}: {v}" for k, v in failed) + "\n"
    return head + "\n".join(lines) + "\n" + tail


def phase_diagram_figure(summary):
    """alpha, V_c / V-bar and the largest-cluster fraction over St' x N: three heat maps.

    Parameters
    ----------
    summary : dict
        From :func:`summarize_sweep` (or :func:`run_sweep`, or
        :func:`load_summary`; any schema version).

    Returns
    -------
    matplotlib.figure.Figure
        Three axes, in the order of :data:`PHASE_QUANTITIES`: alpha,
        V_c / V-bar, largest-cluster fraction (side by side; one above the
        other beyond 4 St' values), then their three colour bars.  St' on x
        (categorical, inf last), N on y; each cell says mean ± standard
        error over seeds; cells without a value are grey and say "n/a".
    """
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    summary = normalize_summary(summary)
    st_axis = summary["st_values"]
    n_axis = summary["n_values"]
    w = 1.9 + 0.65 * len(st_axis)  # one map with its colour bar, inches
    h = 1.2 + 0.5 * len(n_axis)
    k = len(PHASE_QUANTITIES)
    stacked = len(st_axis) > 4
    fig = Figure(figsize=(w, k * h) if stacked else (k * w, h + 0.3), dpi=100,
                 layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(k, 1) if stacked else fig.subplots(1, k)
    for ax, (q, (title, cmap, limits)) in zip(axes, PHASE_QUANTITIES.items()):
        m = np.full((len(n_axis), len(st_axis)), np.nan)
        e = np.full_like(m, np.nan)
        for c in summary["cells"]:
            i, j = n_axis.index(c["n"]), st_axis.index(c["st"])
            m[i, j], e[i, j] = c[q]["mean"], c[q]["err"]
        cm = colormaps[cmap].with_extremes(bad="#cccccc")
        finite = m[np.isfinite(m)]
        lo, hi = limits or ((finite.min(), finite.max()) if finite.size else (0.0, 1.0))
        im = ax.imshow(np.ma.masked_invalid(m), origin="lower", cmap=cm, aspect="auto",
                       vmin=lo, vmax=hi)
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                txt = "n/a" if not np.isfinite(m[i, j]) else (
                    f"{m[i, j]:.2f}" + (f"\n± {e[i, j]:.2f}" if np.isfinite(e[i, j]) else ""))
                lum = 0.5 if not np.isfinite(m[i, j]) else \
                    np.dot(im.cmap(im.norm(m[i, j]))[:3], [0.299, 0.587, 0.114])
                ax.text(j, i, txt, ha="center", va="center", fontsize=8,
                        color="black" if lum > 0.5 else "white")
        ax.set_xticks(range(len(st_axis)), [_st_tag(s) for s in st_axis])
        ax.set_yticks(range(len(n_axis)), [str(n) for n in n_axis])
        ax.set_xlabel("St'")
        ax.set_ylabel("N (spheres in 6 x 2 x 80)")
        ax.set_title(title)
        fig.colorbar(im, ax=ax, shrink=0.85)
    return fig
