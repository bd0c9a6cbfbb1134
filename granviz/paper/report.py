"""The self-contained HTML report of ``granviz reproduce`` and its Markdown table.

The report is one HTML file: inline CSS, images as ``data:`` URIs, no
scripts, fonts or links to anything outside the file, so it opens offline
and can be mailed around.  It shows the Fig. 1 and Fig. 2 analogues and
Table II side by side with the paper's numbers (the table dict of
:func:`granviz.paper.reproduce.build_table2`).
"""

from __future__ import annotations

import html
import math
import os

__all__ = ["format_value", "table2_rows", "table2_markdown", "variants_markdown", "report_html",
           "write_report", "insert_section"]

_NAMES = {"V_c": "V_c (U0)", "V_bar": "V-bar (U0)", "f_c_over_f0": "f_c / f0",
          "f_s_over_f0": "f_s / f0", "alpha": "alpha"}
_FMT = {"V_c": ".3f", "V_bar": ".3f", "f_c_over_f0": ".1f", "f_s_over_f0": ".0f",
        "alpha": ".3f"}
_QUANTITIES = ("V_c", "V_bar", "f_c_over_f0", "f_s_over_f0", "alpha")


def _num(x):
    if x is None:
        return math.nan
    if isinstance(x, str):
        return {"inf": math.inf, "-inf": -math.inf}.get(x, math.nan)
    return float(x)


def format_value(mean, err=None, spec=".3f"):
    """``"m +- e"`` (or ``"m"``; ``"n/a"`` for NaN) with the format ``spec``."""
    m = _num(mean)
    if not math.isfinite(m):
        return "n/a"
    s = format(m, spec)
    e = _num(err)
    if err is not None and math.isfinite(e):
        s += " ± " + format(e, spec)
    return s


def _signed(x, spec):
    x = _num(x)
    return "n/a" if not math.isfinite(x) else format(x, "+" + spec)


def table2_rows(table):
    """Rows of the comparison: one per (run, quantity) present in the paper.

    Returns
    -------
    list of dict
        ``run``, ``quantity`` (display name), ``paper``, ``ours``,
        ``difference`` (ours - paper), ``relative`` (percent), ``n_sigma``,
        ``z (one run)``: formatted strings (see
        :func:`granviz.paper.table2.compare_with_paper`).
    """
    rows = []
    for label, comp in table.get("comparison", {}).items():
        for q in _QUANTITIES:
            c = comp[q]
            spec = _FMT[q]
            paper = format_value(c["paper"], c["paper_err"] if q == "alpha" else None, spec)
            rel = _num(c["rel"])
            nsig = _num(c["n_sigma"])
            z1 = _num(c.get("z_single"))
            rows.append({"run": f"({label})", "quantity": _NAMES[q], "paper": paper,
                         "ours": format_value(c["ours"], c["err"], spec),
                         "difference": _signed(c["diff"], spec),
                         "relative": "n/a" if not math.isfinite(rel) else f"{100 * rel:+.0f} %",
                         "n_sigma": "n/a" if not math.isfinite(nsig) else f"{nsig:+.1f}",
                         "z (one run)": "n/a" if not math.isfinite(z1) else f"{z1:+.1f}"})
    return rows


def _ours_rows(table):
    rows = []
    for label, r in table.get("runs", {}).items():
        row = {"run": f"({label})", "St'": format(_num(r["st"]), "g"), "N": str(r["n"]),
               "seeds": str(r["n_seeds"])}
        for q in _QUANTITIES:
            row[_NAMES[q]] = format_value(r[q]["mean"], r[q]["err"], _FMT[q])
        rows.append(row)
    return rows


_VARIANTS = (
    ("alpha_volume_rule", "alpha", "volume density rule (sphere volume per slab) instead of count"),
    ("alpha_parzen_cubic", "alpha", "cubic Parzen window (scipy) instead of the NR triangular"),
    ("alpha_unbinned", "alpha", "least squares through every frequency (no log bins)"),
    ("alpha_from_2fc", "alpha", "fit from 2 f_c (above the cluster peak) to f_s"),
    ("alpha_mean_of_segments", "alpha", "mean of 4 segments per seed, then over seeds"),
    ("V_c_unsmoothed", "V_c", "{bin} kymograph bins (no smoothing)"),
    ("alpha_unsmoothed_V_c", "alpha", "alpha fitted from that unsmoothed f_c up to f_s"),
)


def _vc_scales(table):
    """(smoothing height, kymograph bin) of the V_c measurement, as text like "4 a"."""
    s = table.get("settings", {})
    h = _num(s.get("vc_bin", s.get("slab_height", 4.0)))
    b = _num(s.get("kymograph_bin", 1.0))
    return f"{h:g} a", f"{b:g} a"


def _sensitivity_rows(table):
    """Other analysis choices on the same data (:func:`granviz.paper.table2.summarize_runs`)."""
    rows = []
    smooth, fine = _vc_scales(table)
    for label, r in table.get("runs", {}).items():
        sens = r.get("sensitivity", {})
        rows.append({"run": f"({label})", "quantity": "alpha",
                     "variant": "as in Table II (count rule, NR triangular window, log bins, "
                                "one fit per seed)",
                     "value": format_value(r["alpha"]["mean"], r["alpha"]["err"])})
        rows.append({"run": f"({label})", "quantity": "alpha",
                     "variant": "one fit to the seed-averaged spectrum",
                     "value": format_value(r.get("alpha_full"))})
        rows.append({"run": f"({label})", "quantity": "V_c",
                     "variant": f"kymograph smoothed over {smooth} (default)",
                     "value": format_value(r["V_c"]["mean"], r["V_c"]["err"])})
        for key, q, name in _VARIANTS:
            st = sens.get(key)
            if st:
                rows.append({"run": f"({label})", "quantity": q,
                             "variant": name.format(bin=fine),
                             "value": format_value(st["mean"], st["err"], _FMT[q])})
    return rows


def _seed_rows(table):
    rows = []
    for label, r in table.get("runs", {}).items():
        per = "seed" if r["V_c"]["method"] == "seeds" else "segment"
        ids = r["seeds"] if per == "seed" else list(range(len(r["V_c"]["values"])))
        tr = r.get("transient", [])
        for i, sid in enumerate(ids):
            row = {"run": f"({label})", "seed / segment": f"{per} {sid}"}
            for q in _QUANTITIES:
                vals = r[q]["values"]
                row[_NAMES[q]] = format_value(vals[i] if i < len(vals) else None, None, _FMT[q])
            row["transient (a/U0)"] = format_value(tr[i] if (per == "seed" and i < len(tr))
                                                   else None, None, ".0f")
            rows.append(row)
    return rows


def _md_table(rows, columns=None):
    if not rows:
        return "(none)\n"
    columns = columns or list(rows[0])
    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        out.append("| " + " | ".join(str(r.get(c, "")) for c in columns) + " |")
    return "\n".join(out) + "\n"


def _settings_lines(table):
    s = table["settings"]
    seeds = s["seeds_per_run"]
    k = sorted(set(seeds.values()))
    return [
        f"hydrodynamics: {s['hydro']}; cell {' x '.join(format(_num(b), 'g') for b in s['box'])}; "
        f"dt = {_num(s['dt']):g} a/U0; runs {', '.join(s['runs'])}; "
        f"{'/'.join(map(str, k))} seed(s) per run",
        f"run length t_end = {_num(s['t_end']):g} a/U0; "
        f"samples every {_num(s['dt_sample']):g} a/U0; "
        f"spectrum over the last {s['n_last']} samples (f0 = {_num(s['f0']):.4g} U0/a); "
        f"{s['n_slabs']} slabs of {_num(s['slab_height']):g} a, density rule '{s['slab_rule']}'; "
        f"window '{s['window']}'; V_c on the kymograph smoothed over {_vc_scales(table)[0]}",
        f"errors: {s['error']}; differences are ours - paper; n_sigma divides by the "
        "combined error (ours, and the paper's 0.03 for alpha); z (one run) divides by the "
        "scatter of a single run among our seeds (the paper's numbers are single runs)",
    ]


_TABLE2_COLUMNS = ["run", "quantity", "paper", "ours", "difference", "relative", "n_sigma",
                   "z (one run)"]


def table2_markdown(table):
    """Table II (paper, ours +- error, difference) and our other numbers, as Markdown."""
    parts = ["### Table II: paper against this reproduction\n"]
    if not table.get("paper_setting", False):
        parts.append("**Not the paper's setting** (shorter record, other hydrodynamics or "
                     "fewer samples): frequencies in f0 are not comparable.\n")
    parts.append("\n".join("- " + line for line in _settings_lines(table)) + "\n")
    parts.append(_md_table(table2_rows(table), _TABLE2_COLUMNS))
    parts.append("\n### All runs (ours)\n")
    parts.append(_md_table(_ours_rows(table)))
    sens = _sensitivity_rows(table)
    if sens:
        parts.append("\n### Other analysis choices on the same data\n")
        parts.append(_md_table(sens, ["run", "quantity", "variant", "value"]))
    notes = [(k, r["note"]) for k, r in table.get("runs", {}).items() if r.get("note")]
    if notes:
        parts.append("\nNotes: " + "; ".join(f"({k}) {n}" for k, n in notes) + "\n")
    return "\n".join(parts)


def variants_markdown(tables, labels=("b", "c", "d"), quantities=_QUANTITIES):
    """Several reproductions side by side (e.g. hydro "sd" against "rpy"), with the paper.

    Parameters
    ----------
    tables : dict
        ``name -> table`` (from :func:`granviz.paper.reproduce.build_table2` or a
        loaded table2.json); the name heads its column.
    labels : sequence of str
        Runs to show.
    quantities : sequence of str
        Table II quantities to show.

    Returns
    -------
    str
        A Markdown table: run, quantity, paper, then mean +- error per variant.
    """
    from granviz.paper.table1 import PAPER_ALPHA_ERR, PAPER_TABLE2
    names = list(tables)
    cols = ["run", "quantity", "paper"] + names
    rows = []
    for label in labels:
        for q in quantities:
            p = PAPER_TABLE2.get(label, {}).get(q)
            row = {"run": f"({label})", "quantity": _NAMES[q],
                   "paper": "n/a" if p is None else format_value(
                       p, PAPER_ALPHA_ERR if q == "alpha" else None, _FMT[q])}
            for name in names:
                r = tables[name].get("runs", {}).get(label)
                row[name] = "n/a" if r is None else format_value(r[q]["mean"], r[q]["err"],
                                                                 _FMT[q])
            rows.append(row)
    return _md_table(rows, cols)


_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.8em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th{background:#eee}td:first-child,th:first-child{text-align:left}
td.l{text-align:left}.warn{background:#fff3cd;border:1px solid #e0c060;padding:.6em 1em}
.note{color:#555;font-size:.9em}img{max-width:100%;border:1px solid #ddd}
code,pre{background:#f5f5f5;padding:.1em .3em}pre{padding:.6em;overflow-x:auto}
"""


def _html_table(rows, columns=None, left=()):
    if not rows:
        return "<p>(none)</p>"
    columns = columns or list(rows[0])
    e = html.escape
    head = "".join(f"<th>{e(c)}</th>" for c in columns)
    body = []
    for r in rows:
        cells = "".join(f"<td{' class=l' if c in left else ''}>{e(str(r.get(c, '')))}</td>"
                        for c in columns)
        body.append(f"<tr>{cells}</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def report_html(table, figures=None, commands=None, title=None):
    """The report as one HTML string (no external references).

    Parameters
    ----------
    table : dict
        As returned by :func:`granviz.paper.reproduce.build_table2`.
    figures : dict, optional
        ``"fig1"``, ``"fig2"``: PNG bytes, embedded as data URIs.
    commands : list of str, optional
        Command lines that produced the results, quoted verbatim.
    title : str, optional

    Returns
    -------
    str
    """
    from granviz.render.figures import png_to_data_uri

    e = html.escape
    figures = figures or {}
    title = title or "granviz: reproduction of Ichiki (1995), Table II and Figs. 1-2"
    out = ["<!DOCTYPE html>", "<html lang='en'><head><meta charset='utf-8'>",
           f"<title>{e(title)}</title><style>{_CSS}</style></head><body>",
           f"<h1>{e(title)}</h1>",
           "<p>K. Ichiki, <i>Hydrodynamic effects in density waves of granular flows</i> "
           "(adap-org/9505004, 1995): spheres settling through a narrow periodic pipe of "
           "viscous fluid (Table I runs (a)-(e), 6 x 2 x 80 cell). Units: length a, velocity "
           "U0, time a/U0.</p>"]
    if not table.get("paper_setting", False):
        out.append("<p class=warn><b>Not the paper's setting.</b> These runs are shorter, "
                   "use fewer samples or other hydrodynamics than the paper; frequencies in "
                   "units of f0 are not comparable with Table II.</p>")
    out.append("<ul>" + "".join(f"<li>{e(x)}</li>" for x in _settings_lines(table)) + "</ul>")

    out.append("<h2>Table II: paper, ours ± error, difference</h2>")
    out.append(_html_table(table2_rows(table), _TABLE2_COLUMNS, left=("quantity",)))
    out.append("<p class=note>f_c = V_c / L_z (return time of the cluster), "
               "f_s = V-bar / 4a (crossing time of one slab), f0 = 1/(n_last dt_sample); "
               "alpha: slope of log S against log f between f_c and f_s.</p>")
    out.append("<h2>All runs (ours)</h2>")
    out.append(_html_table(_ours_rows(table)))

    for key, cap in (("fig1", "Fig. 1 analogue: density along z against time for the first "
                      "6000 a/U0 of runs (a) St' = 0, (b) St' = 10, (c) St' = 100; dark = "
                      "dense."),
                     ("fig2", "Fig. 2 analogue: slab-density power spectra of runs (b)-(e), "
                      "averaged over slabs and seeds, offset by two decades per run; dashed "
                      "lines: power-law fits between f_c and f_s (arrows).")):
        if key in figures:
            out.append(f"<h2>{'Fig. 1' if key == 'fig1' else 'Fig. 2'}</h2>")
            out.append(f"<figure><img alt='{e(key)}' src='{png_to_data_uri(figures[key])}'>"
                       f"<figcaption class=note>{e(cap)}</figcaption></figure>")

    sens = _sensitivity_rows(table)
    if sens:
        out.append("<h2>Other analysis choices on the same data</h2>")
        out.append(_html_table(sens, ["run", "quantity", "variant", "value"],
                               left=("quantity", "variant")))
    out.append("<h2>Per seed</h2>")
    out.append(_html_table(_seed_rows(table)))
    notes = [(k, r["note"]) for k, r in table.get("runs", {}).items() if r.get("note")]
    if notes:
        out.append("<h2>Notes</h2><ul>" + "".join(f"<li>({e(k)}) {e(n)}</li>" for k, n in notes)
                   + "</ul>")
    if commands:
        out.append("<h2>Commands</h2><pre>" + e("\n".join(commands)) + "</pre>")
    s = table["settings"]
    out.append(f"<p class=note>granviz {e(str(s.get('granviz_version', '')))}; "
               "this file is self-contained (no external resources).</p>")
    out.append("</body></html>")
    return "\n".join(out)


def write_report(path, table, figures=None, commands=None, title=None):
    """Write :func:`report_html` to ``path`` (atomically); returns ``path``."""
    text = report_html(table, figures, commands=commands, title=title)
    tmp = os.fspath(path) + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)
    return path


def insert_section(path, section_html, section_id="claims"):
    """Put ``section_html`` into the written report ``path``, before its Commands.

    ``section_html`` must be one ``<section id='<section_id>'>...</section>``
    (as :func:`granviz.paper.claims.claims_html` gives); a section with that
    id already in the file is replaced, so running again does not add a
    second copy.  Written atomically; returns ``path``.
    """
    import re

    start = f"<section id='{section_id}'>"
    if not section_html.lstrip().startswith(start):
        raise ValueError(f"section_html must start with {start!r}")
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    text = re.sub(re.escape(start) + r".*?</section>\n?", "", text, flags=re.DOTALL)
    for anchor in ("<h2>Commands</h2>", "<p class=note>granviz ", "</body>"):
        i = text.find(anchor)
        if i >= 0:
            break
    else:
        raise ValueError(f"{path} is not a granviz report (no </body>)")
    text = text[:i] + section_html.strip() + "\n" + text[i:]
    tmp = os.fspath(path) + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, path)
    return path
