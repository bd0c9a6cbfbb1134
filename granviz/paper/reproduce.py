"""``granviz reproduce``: Table II and Figs. 1-2 of Ichiki (1995) with error bars.

The paper's runs (Table I: (a)-(e), all N spheres in a 6 x 2 x 80 cell) are
run for several seeds each, every run into its own HDF5 run file
(:func:`granviz.paper.table1.plan_runs`, :func:`granviz.runs.campaign.run_all`);
each file is analysed as in the paper and the seeds give the error bars
(:mod:`granviz.paper.table2`); :func:`reproduce` does all of it and writes
``report.html`` (:mod:`granviz.paper.report`) and ``table2.json``.
"""

from __future__ import annotations

import math
import os

import numpy as np

from granviz.checks import json_safe
from granviz.paper.table1 import (DEFAULT_T_END, KYMO_T_MAX, N_LAST, PAPER_ALPHA_ERR, PAPER_TABLE2,
                                  RUN_LABELS, TRANSIENT_ALLOWANCE, plan_runs)
from granviz.paper.table2 import analyze_run, choose_n_last, compare_with_paper, summarize_runs
from granviz.runs.campaign import run_all

__all__ = ["build_table2", "display_command", "reproduce"]

def build_table2(specs, t_end=None, n_last=None, window="triangular", with_figures=True,
                 vc_bin=None):
    """Analyse finished run files and assemble the table and the figures.

    Parameters
    ----------
    specs : sequence of RunSpec
        Their files must be complete.
    t_end : float, optional
        Analyse samples up to this time (a/U0).
    n_last : int, optional
        Spectral record length (default 16384, or the largest power of two
        every run holds).
    window : str
    with_figures : bool
        Also return PNG bytes of the Fig. 1 and Fig. 2 analogues.
    vc_bin : float, optional
        Smoothing height of the kymograph for V_c, a (default: the slab
        height; see :func:`analyze_run`).

    Returns
    -------
    table : dict
        JSON-able (after :func:`json_safe`) table: ``settings``, ``paper``,
        ``runs`` (label -> :func:`summarize_runs` without arrays),
        ``comparison`` (:func:`compare_with_paper`), ``paper_setting``
        (True when n_last = 16384 and every run reaches 6000 a/U0).
    figures : dict
        ``"fig1"``, ``"fig2"``: PNG bytes (empty dict without figures).
    """
    from granviz.runs.runfile import open_run

    specs = list(specs)
    if not specs:
        raise ValueError("specs is empty")
    if n_last is None:
        counts = []
        for s in specs:
            with open_run(s.path) as rf:
                t = rf.sample_times
            counts.append(int(np.count_nonzero(t <= (np.inf if t_end is None else t_end + 1e-9))))
        n_last = choose_n_last(min(counts), None)
    by_label = {}
    for s in specs:
        by_label.setdefault(s.label, []).append(s)
    analyses, summaries = {}, {}
    for label, group in by_label.items():
        fig_kymo = with_figures and label in ("a", "b", "c")
        analyses[label] = [analyze_run(s.path, t_end=t_end, n_last=n_last, window=window,
                                       kymo_t_max=KYMO_T_MAX if (fig_kymo and i == 0) else None,
                                       vc_bin=vc_bin)
                           for i, s in enumerate(group)]
        summ = summarize_runs(analyses[label], window=window)
        p = group[0].params
        summ.update(label=label, st=p.st, n=p.n, hydro=p.hydro, box=list(p.box), dt=p.dt,
                    t_end=analyses[label][0]["t_last"],
                    files=[os.path.basename(s.path) for s in group])
        summaries[label] = summ
    a_any = next(iter(analyses.values()))[0]
    settings = {
        "runs": list(by_label), "seeds_per_run": {k: len(v) for k, v in by_label.items()},
        "hydro": specs[0].params.hydro, "dt": specs[0].params.dt,
        "box": list(specs[0].params.box), "t_end": min(s["t_end"] for s in summaries.values()),
        "dt_sample": a_any["dt_sample"], "n_last": n_last,
        "f0": 1.0 / (n_last * a_any["dt_sample"]),
        "n_slabs": int(round(a_any["lz"] / a_any["slab_height"])),
        "slab_height": a_any["slab_height"], "slab_rule": a_any["slab_rule"],
        "kymograph_rule": a_any["kymograph_rule"], "window": window,
        "kymograph_bin": a_any["kymo_bin"], "vc_bin": a_any["vc_bin"],
        "transient_allowance": TRANSIENT_ALLOWANCE,
        "error": "standard error over seeds (std/sqrt(K)); with one seed, over 4 segments",
    }
    from granviz import __version__
    settings["granviz_version"] = __version__
    paper_setting = (n_last == N_LAST and settings["t_end"] >= KYMO_T_MAX - 1e-9
                     and settings["hydro"] == "sd")
    runs_json = {}
    for label, s in summaries.items():
        runs_json[label] = {k: v for k, v in s.items() if k != "spectrum"}
        runs_json[label]["fit_line"] = s["spectrum"]["fit"]
    table = {"schema": "granviz.table2", "schema_version": 1, "settings": settings,
             "paper_setting": bool(paper_setting),
             "paper": {k: {**v, "alpha_err": PAPER_ALPHA_ERR} for k, v in PAPER_TABLE2.items()},
             "runs": runs_json, "comparison": compare_with_paper(summaries)}
    figures = {}
    if with_figures:
        figures = _figures(analyses, summaries)
    return table, figures


def _figures(analyses, summaries):
    from granviz.render.figures import fig1_kymographs, fig2_spectra, fig_to_png_bytes

    out = {}
    k_runs = []
    for label in ("a", "b", "c"):
        if label in analyses and "kymo_fig" in analyses[label][0]:
            a = analyses[label][0]
            st = a["params"].st
            k_runs.append((f"({label}) St' = {st:g}, seed {a['params'].seed}", a["kymo_fig"],
                           a["t_fig"], a["lz"]))
    if k_runs:
        fig = fig1_kymographs(k_runs, t_max=KYMO_T_MAX)
        fig.suptitle("Density along z against time, first 6000 a/U0 (dark = dense)")
        out["fig1"] = fig_to_png_bytes(fig)
    s_runs = []
    for label in ("b", "c", "d", "e"):
        if label not in summaries:
            continue
        s = summaries[label]
        sp = s["spectrum"]
        fc, fs = s["f_c_over_f0"]["mean"], s["f_s_over_f0"]["mean"]
        s_runs.append((label, sp["f_over_f0"], sp["S"], sp["fit"],
                       fc if np.isfinite(fc) and fc > 0 else None,
                       fs if np.isfinite(fs) and fs > 0 else None))
    if s_runs:
        fig = fig2_spectra(s_runs)
        n_seeds = max(summaries[r[0]]["n_seeds"] for r in s_runs)
        fig.axes[0].set_title(f"Slab-density spectra (mean of {n_seeds} seed(s)); "
                              "dashed: fit; arrows: f_c, f_s", fontsize=9)
        out["fig2"] = fig_to_png_bytes(fig)
    return out


def display_command(command, out_dir):
    """``command`` with the output directory shown as ``DIR``.

    A result written for others (``table2.md``, the report) must not carry
    this machine's paths; every word of ``command`` that names ``out_dir``
    (as given, absolute or resolved) becomes ``DIR``.

    Parameters
    ----------
    command : str
        A shell command line.
    out_dir : str or os.PathLike

    Returns
    -------
    str
    """
    import shlex

    d = os.fspath(out_dir)
    names = {os.path.normpath(x) for x in (d, os.path.abspath(d), os.path.realpath(d))}
    try:
        words = shlex.split(command)
    except ValueError:  # unbalanced quotes: leave the text alone but for the plain path
        return command.replace(os.path.abspath(d), "DIR")
    out = []
    for w in words:
        if w and os.path.normpath(w) in names:
            out.append("DIR")
        elif w.startswith("--out=") and os.path.normpath(w[6:]) in names:
            out.append("--out=DIR")
        else:
            out.append(shlex.quote(w))
    return " ".join(out)


def reproduce(out_dir, runs=RUN_LABELS, seeds=3, t_end=None, workers=2, hydro="sd", dt=None,
              n_last=None, progress=True, window="triangular", commands=None, rest_speed=None,
              rest_overlap=None):
    """Run the paper's runs (skipping finished ones), analyse them, write the report.

    Parameters
    ----------
    out_dir : str or os.PathLike
        Directory for the run files, ``report.html`` and ``table2.json``
        (created if missing).
    runs : str or sequence of str
        Paper runs among "a".."e".
    seeds : int
        Seeds per run.
    t_end : float, optional
        Run length, a/U0 (default :data:`DEFAULT_T_END`).
    workers : int
        Parallel processes.
    hydro : {"none", "rpy", "sd"}
    dt : float, optional
        Time step, a/U0.
    rest_speed : float, optional
        Resting threshold, U0 (default: SimParams' own).
    rest_overlap : float, optional
        Overlap of a deferred rest, a (default: SimParams' own).
    n_last : int, optional
        Spectral record (default 16384 when the runs are long enough).
    progress : bool
    window : str
        Data window of the spectra.
    commands : list of str, optional
        Command lines quoted in the report and in ``table2.md``.  They are
        meant to be copied to another machine, so ``out_dir`` in them is
        shown as ``DIR`` (:func:`display_command`).

    Also writes ``table2.md`` (:func:`granviz.paper.report.table2_markdown`),
    ``fig1_kymographs.png`` and ``fig2_spectra.png`` to ``out_dir``.

    Returns
    -------
    dict
        ``table`` (as written to table2.json, not yet :func:`json_safe`),
        ``report`` and ``table_path`` (paths), ``results`` (:func:`run_all`).
    """
    import json

    from granviz.paper.report import write_report

    commands = [display_command(c, out_dir) for c in commands] if commands else None
    t_end = DEFAULT_T_END if t_end is None else float(t_end)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be a positive time, got {t_end!r}")
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    specs = plan_runs(out_dir, runs=runs, seeds=seeds, hydro=hydro, dt=dt,
                      rest_speed=rest_speed, rest_overlap=rest_overlap)
    results = run_all(specs, t_end, workers=workers, progress=progress)
    table, figures = build_table2(specs, t_end=t_end, n_last=n_last, window=window)
    # wall time of the runs simulated in this call (skipped ones cost nothing)
    table["settings"]["wall_time_this_call_s"] = {
        k: r["wall_time"] for k, r in results.items() if r["status"] != "skipped"}
    table_path = os.path.join(out_dir, "table2.json")
    with open(table_path + ".tmp", "w") as fh:
        json.dump(json_safe(table), fh, indent=1, allow_nan=False)
    os.replace(table_path + ".tmp", table_path)
    from granviz.paper.report import table2_markdown
    md = table2_markdown(table)
    if commands:
        md += "\nCommands:\n\n" + "\n".join(f"    {c}" for c in commands) + "\n"
    _write(os.path.join(out_dir, "table2.md"), md.encode("utf-8"))
    for key, name in (("fig1", "fig1_kymographs.png"), ("fig2", "fig2_spectra.png")):
        if key in figures:
            _write(os.path.join(out_dir, name), figures[key])
    report = os.path.join(out_dir, "report.html")
    write_report(report, table, figures, commands=commands)
    return {"table": table, "report": report, "table_path": table_path, "results": results}


def _write(path, data):
    with open(path + ".tmp", "wb") as fh:
        fh.write(data)
    os.replace(path + ".tmp", path)
