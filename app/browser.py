"""Helpers to drive the dashboard in headless Chromium (tests, measurements, screenshots).

- :func:`start_server` / :func:`stop_server`: ``granviz serve`` in a
  subprocess on a free port of 127.0.0.1, waited for via its
  ``/granviz/status`` route;
- :func:`launch_browser`: Debian's Chromium through Playwright's sync API,
  with flags that keep it from calling home;
- :data:`DEEP_JS`, :func:`deep_text_js`: find elements inside the open
  shadow roots Panel renders its components into.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "DEEP_JS", "CANVAS_TEXT_JS", "LAYOUT_BOXES_JS", "IMG_SRC_JS", "IMG_READY_JS", "free_port",
           "start_server", "stop_server", "status", "launch_browser", "deep_text_js",
           "chromium_available"]

#: Debian's Chromium; GRANVIZ_CHROMIUM overrides.
CHROMIUM = os.environ.get("GRANVIZ_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]

#: JS: text of the first element matching a CSS selector, searching open
#: shadow roots (Panel renders each component in its own shadow root).
DEEP_JS = """
window.__gvDeep = function(sel, inner) {
  function find(root, s) {
    const r = root.querySelector(s);
    if (r) return r;
    for (const el of root.querySelectorAll('*')) {
      if (el.shadowRoot) { const x = find(el.shadowRoot, s); if (x) return x; }
    }
    return null;
  }
  const host = find(document, sel);
  if (!host || !inner) return host;
  return find(host.shadowRoot || host, inner);
};
"""


def free_port():
    """A TCP port on 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(port, max_sims=2, extra_args=(), env=None, timeout=90.0, run_dir=None):
    """Start ``granviz serve`` in a subprocess and wait until it answers.

    Returns
    -------
    subprocess.Popen
        Stop it with :func:`stop_server`.
    """
    cmd = [sys.executable, "-m", "granviz.cli", "serve", "--port", str(port),
           "--max-sims", str(max_sims), *extra_args]
    if run_dir is not None:
        cmd += ["--run-dir", os.fspath(run_dir)]
    e = dict(os.environ if env is None else env)
    e.setdefault("OPENBLAS_NUM_THREADS", "1")
    e.setdefault("OMP_NUM_THREADS", "1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=e,
                            start_new_session=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            out = proc.stdout.read().decode(errors="replace")
            raise RuntimeError(f"granviz serve exited with {proc.returncode}:\n{out}")
        try:
            status(port, timeout=1.0)
            return proc
        except OSError:
            time.sleep(0.2)
    stop_server(proc)
    raise RuntimeError(f"granviz serve did not answer on port {port} within {timeout} s")


def stop_server(proc, timeout=15.0):
    """Interrupt the server (as Ctrl-C would) and wait; kill if it hangs."""
    import signal
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    if proc.stdout is not None:
        proc.stdout.close()


def status(port, timeout=2.0):
    """The server's ``/granviz/status`` JSON as a dict."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/granviz/status",
                                timeout=timeout) as r:
        return json.loads(r.read().decode())


def chromium_available():
    """True if Debian's Chromium is installed where :func:`launch_browser` looks."""
    return os.path.exists(CHROMIUM)


def launch_browser(playwright):
    """Headless Debian Chromium with the flags of the test suite."""
    return playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def deep_text_js(selector):
    """JS expression: trimmed text of ``selector`` (shadow roots searched), or null.

    For a component host, the text of its shadow root (where Panel renders it).
    """
    return (f"(() => {{ const e = window.__gvDeep({json.dumps(selector)}); "
            f"return e ? (e.shadowRoot ? e.shadowRoot.textContent : e.textContent).trim() "
            f": null; }})()")


#: JS expression: true once the particle panel shows a rendered frame.
IMG_READY_JS = ("(() => { const i = window.__gvDeep('.gv-particles', 'img'); "
                "return i !== null && i.getAttribute('alt') === 'particles'; })()")

#: JS expression: the src of the particle image, or null.
IMG_SRC_JS = ("(() => { const i = window.__gvDeep('.gv-particles', 'img'); "
              "return i ? i.getAttribute('src') : null; })()")


#: JS (an init script): records where every canvas draws text. Bokeh draws
#: titles, axis labels and tick labels with ``fillText`` into its canvases,
#: so their boxes are not in the DOM; this wraps ``fillText`` and keeps, per
#: canvas, the boxes drawn since the canvas was last cleared as a whole (a
#: repaint), in CSS pixels of the page.
CANVAS_TEXT_JS = """
(() => {
  const P = CanvasRenderingContext2D.prototype;
  const fill = P.fillText, clear = P.clearRect;
  const log = new WeakMap();
  window.__gvCanvases = new Set();
  P.clearRect = function(x, y, w, h) {
    const m = this.getTransform();
    if (Math.abs(w * m.a) >= this.canvas.width && Math.abs(h * m.d) >= this.canvas.height)
      log.set(this.canvas, []);
    return clear.apply(this, arguments);
  };
  P.fillText = function(text, x, y) {
    const t = String(text);
    if (t.trim()) {
      const mt = this.measureText(t), m = this.getTransform();
      const xs = [x - mt.actualBoundingBoxLeft, x + mt.actualBoundingBoxRight];
      const ys = [y - mt.actualBoundingBoxAscent, y + mt.actualBoundingBoxDescent];
      const px = [], py = [];
      for (const u of xs) for (const v of ys) {
        px.push(m.a * u + m.c * v + m.e);
        py.push(m.b * u + m.d * v + m.f);
      }
      if (!log.has(this.canvas)) log.set(this.canvas, []);
      log.get(this.canvas).push({text: t, box: [Math.min(...px), Math.min(...py),
                                                Math.max(...px), Math.max(...py)]});
      window.__gvCanvases.add(this.canvas);
    }
    return fill.apply(this, arguments);
  };
  window.__gvCanvasTexts = function(canvas) { return log.get(canvas) || []; };
})();
"""

#: JS expression: the text boxes the layout test checks, in CSS pixels of the
#: page, as ``{texts: [{group, text, box: [x0, y0, x1, y1], clip: [...]}],
#: width}``. ``group`` is the CSS class of the component a text belongs to
#: (``gv-kymo``, ``gv-spectrum``, ``gv-readouts``, ``gv-particles``,
#: ``header``); ``clip`` is the box the text must stay inside (its canvas,
#: or its component). Needs :data:`DEEP_JS` and :data:`CANVAS_TEXT_JS`.
LAYOUT_BOXES_JS = """
(() => {
  const out = [];
  const rect = r => [r.left, r.top, r.right, r.bottom];
  function group(el) {
    for (let e = el; e; ) {
      for (const c of ['gv-kymo', 'gv-spectrum', 'gv-colorbar'])
        if (e.classList && e.classList.contains(c)) return c;
      if (e.parentElement) e = e.parentElement;
      else { const r = e.getRootNode(); e = r && r.host ? r.host : null; }
    }
    return null;
  }
  for (const cv of window.__gvCanvases) {
    if (!cv.isConnected) continue;
    const g = group(cv);
    if (!g) continue;
    const r = cv.getBoundingClientRect();
    const sx = r.width / cv.width, sy = r.height / cv.height;
    for (const t of window.__gvCanvasTexts(cv)) {
      const b = t.box;
      out.push({group: g, text: t.text, clip: rect(r),
                box: [r.left + b[0] * sx, r.top + b[1] * sy,
                      r.left + b[2] * sx, r.top + b[3] * sy]});
    }
  }
  function textBox(el) {
    const range = document.createRange();
    range.selectNodeContents(el);
    return rect(range.getBoundingClientRect());
  }
  const readouts = window.__gvDeep('.gv-readouts');
  if (readouts) {
    const root = readouts.shadowRoot || readouts;
    const host = rect(readouts.getBoundingClientRect());
    const cells = root.querySelectorAll('div > span[style*="nowrap"], .gv-status');
    for (const c of cells)
      out.push({group: 'gv-readouts', text: c.textContent.trim(), box: textBox(c), clip: host});
  }
  const parts = window.__gvDeep('.gv-particles');
  if (parts) {
    const root = parts.shadowRoot || parts;
    const head = root.querySelector('div > div') || root.querySelector('div');
    if (head)
      out.push({group: 'gv-particles', text: head.textContent.trim(), box: textBox(head),
                clip: rect(parts.getBoundingClientRect())});
  }
  for (const a of document.querySelectorAll('#header .title')) {
    if (a.textContent.trim())
      out.push({group: 'header', text: a.textContent.trim(), box: textBox(a),
                clip: rect(document.querySelector('#header').getBoundingClientRect())});
  }
  return {texts: out, width: document.documentElement.clientWidth};
})()
"""
