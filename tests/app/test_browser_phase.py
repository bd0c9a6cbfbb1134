"""The phase-diagram panel in a real browser: a click on a cell runs that cell live.

``granviz serve --phase-diagram FILE`` in a subprocess with a small
constructed sweep summary (St' 0, 3, 10, inf x N 12, 20; one seed a cell,
each cell's V_c / V-bar a different number, so the text drawn in a cell
finds it). Chromium (Playwright) clicks the cells where the canvas drew their
text; the running simulation's St' and N are read from the server's
``/granviz/status`` and the dashboard's readouts.
"""

import json
import math

import pytest

from granviz.cli.browser import (CANVAS_TEXT_JS, DEEP_JS, deep_text_js,
                                 free_port, start_server, status, stop_server)
from granviz.studies.sweep import summarize_sweep, write_phase_diagram_assets

ST_VALUES = (0.0, 3.0, 10.0, math.inf)
N_VALUES = (12, 20)

#: JS: the texts drawn in the phase-diagram canvas, with their centres in the
#: viewport (CSS px). Needs DEEP_JS's page and CANVAS_TEXT_JS.
PHASE_TEXTS_JS = """
(() => {
  const out = [];
  for (const cv of window.__gvCanvases) {
    if (!cv.isConnected) continue;
    let e = cv, inside = false;
    while (e) {
      if (e.classList && e.classList.contains('gv-phase-plot')) { inside = true; break; }
      if (e.parentElement) e = e.parentElement;
      else { const r = e.getRootNode(); e = r && r.host ? r.host : null; }
    }
    if (!inside) continue;
    const r = cv.getBoundingClientRect();
    const sx = r.width / cv.width, sy = r.height / cv.height;
    for (const t of window.__gvCanvasTexts(cv))
      out.push({text: t.text, x: r.left + 0.5 * (t.box[0] + t.box[2]) * sx,
                y: r.top + 0.5 * (t.box[1] + t.box[3]) * sy});
  }
  return out;
})()
"""


def _cell_value(k):
    """V_c / V-bar of the k-th cell (St' major): 0.11, 0.21, ... all different."""
    return round(0.11 + 0.1 * k, 2)


def _summary():
    runs = []
    for k, (st, n) in enumerate((st, n) for st in ST_VALUES for n in N_VALUES):
        runs.append({"st": st, "n": n, "seed": 0, "V_c_over_V_bar": _cell_value(k),
                     "alpha": -1.0 - 0.05 * k, "largest_cluster_fraction": 0.04 + 0.1 * k})
    s = summarize_sweep(runs)
    s["settings"] = {"hydro": "sd", "t_end": 7920.0, "seeds": 1, "box": [6.0, 2.0, 80.0]}
    return s


def _label(st, n):
    k = [(s, m) for s in ST_VALUES for m in N_VALUES].index((st, n))
    return f"{_cell_value(k):.2f}"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    out = tmp_path_factory.mktemp("phase")
    path = write_phase_diagram_assets(_summary(), out)["json"]
    port = free_port()
    proc = start_server(port, max_sims=1, extra_args=["--phase-diagram", path])
    yield port
    stop_server(proc)


def _wait(pg, expr, timeout=30.0):
    pg.wait_for_function(expr, timeout=int(timeout * 1000), polling=50)


def _click_text(pg, text):
    """Click where the phase diagram drew ``text`` (a cell's value)."""
    pg.locator(".gv-phase-plot").first.scroll_into_view_if_needed()
    _wait(pg, f"{PHASE_TEXTS_JS}.some(t => t.text === {json.dumps(text)})")
    hit = [t for t in pg.evaluate(PHASE_TEXTS_JS) if t["text"] == text]
    assert len(hit) == 1, hit
    pg.mouse.click(hit[0]["x"], hit[0]["y"])


#: JS function (selector): the text an element shows, shadow roots included,
#: style sheets left out, white space collapsed.
SHOWN_TEXT_JS = """(sel) => {
  function txt(n) {
    if (n.nodeType === 3) return n.data;
    if (n.nodeType !== 1 || ['STYLE', 'LINK', 'SCRIPT'].includes(n.tagName)) return '';
    let s = '';
    if (n.shadowRoot) for (const c of n.shadowRoot.childNodes) s += txt(c);
    for (const c of n.childNodes) s += txt(c);
    return s;
  }
  const h = window.__gvDeep(sel);
  return h ? txt(h).replace(/\\s+/g, ' ').trim() : null;
}"""


def _slider_title(pg, sel):
    return pg.evaluate(SHOWN_TEXT_JS, sel)


def _running(port, st, n):
    return any(r["st"] == st and r["n"] == n and r["status"] == "running"
               for r in status(port)["runs"])


def test_a_click_on_a_cell_runs_it_and_cells_off_the_sliders_are_refused(served, browser):
    port = served
    pg = browser.new_page(viewport={"width": 1280, "height": 800})
    pg.add_init_script(DEEP_JS)
    pg.add_init_script(CANVAS_TEXT_JS)
    try:
        pg.goto(f"http://127.0.0.1:{port}/?hydro=none&n=20&st=10")
        _wait(pg, f"{deep_text_js('.gv-status')} === 'running'", timeout=90)
        assert _running(port, 10.0, 20)

        # St' = 0, N = 12: the sliders take it and the run restarts with it
        _click_text(pg, _label(0.0, 12))
        _wait(pg, f"{deep_text_js('.gv-st')} === '0' && {deep_text_js('.gv-n')} === '12'"
                  f" && {deep_text_js('.gv-status')} === 'running'")
        assert _running(port, 0.0, 12)
        # the sliders show the cell too (their titles, in their shadow roots)
        assert _slider_title(pg, ".gv-st-slider") == "St' (live): 0"
        # (the title, then the slider's own value)
        assert _slider_title(pg, ".gv-n-slider").startswith("N spheres (restarts): 12")

        # St' = inf is the slider's inf
        _click_text(pg, _label(math.inf, 20))
        _wait(pg, f"{deep_text_js('.gv-st')} === '∞' && {deep_text_js('.gv-n')} === '20'")
        assert _running(port, math.inf, 20)

        # St' = 3 is no choice of the slider: refused, with a note, the run goes on
        _click_text(pg, _label(3.0, 12))
        _wait(pg, f"({deep_text_js('.gv-phase-note')} || '').includes('not on the St')")
        assert _running(port, math.inf, 20)
        assert pg.evaluate(deep_text_js(".gv-st")) == "∞"

        # the colour menu: the cells then show the largest-cluster fraction
        pg.locator(".gv-phase-quantity button", has_text="largest cluster").click()
        _wait(pg, f"{PHASE_TEXTS_JS}.some(t => t.text === '0.04')")
        assert not any(t["text"] == _label(0.0, 12) for t in pg.evaluate(PHASE_TEXTS_JS))
    finally:
        pg.close()
