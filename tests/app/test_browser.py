"""The served dashboard in a real browser (Playwright driving Debian's Chromium).

One ``granviz serve`` subprocess on a free port of 127.0.0.1 serves every
test here. Every request the browser makes is recorded and must go to
127.0.0.1: the dashboard works without internet.
"""

import json
import time

import numpy as np
import pytest

from granviz.cli.browser import (DEEP_JS, IMG_READY_JS, IMG_SRC_JS, deep_text_js,
                         free_port, start_server, status, stop_server)


@pytest.fixture(scope="module")
def server():
    port = free_port()
    proc = start_server(port, max_sims=2)
    yield port
    stop_server(proc)


@pytest.fixture
def page(browser):
    pg = browser.new_page(viewport={"width": 1280, "height": 800})
    pg.add_init_script(DEEP_JS)
    pg.requests = []
    pg.on("request", lambda r: pg.requests.append(r.url))
    yield pg
    if not pg.is_closed():
        pg.close()


def text(pg, sel):
    return pg.evaluate(deep_text_js(sel))


def wait_js(pg, expr, timeout=60.0):
    pg.wait_for_function(expr, timeout=int(timeout * 1000), polling=50)


def wait_running(pg, t_min=0.0, timeout=90.0):
    wait_js(pg, f"{deep_text_js('.gv-status')} === 'running' && "
                f"parseFloat({deep_text_js('.gv-time')}) > {t_min}", timeout)


def canvas_png(pg, sel):
    """Screenshot (PNG bytes) of the first element matching ``sel``."""
    return pg.locator(sel).first.screenshot()


def grey_std(png):
    from io import BytesIO

    from PIL import Image
    return float(np.asarray(Image.open(BytesIO(png)).convert("L"), float).std())


def assert_all_local(requests, port):
    assert requests, "the browser made no request at all"
    outside = [u for u in requests
               if not (u.startswith(f"http://127.0.0.1:{port}/")
                       or u.startswith(f"ws://127.0.0.1:{port}/")
                       or u.startswith("data:") or u.startswith("blob:"))]
    assert not outside, f"requests left 127.0.0.1: {outside[:5]}"


def test_panels_st_slider_pause_and_bad_upload(server, page):
    port = server
    page.goto(f"http://127.0.0.1:{port}/?hydro=rpy&n=30&speed=100")
    # the first browser test of a fresh clone: its server compiles every numba
    # kernel first (measured: past 90 s in a fresh-check on 2 shared cores)
    wait_running(page, t_min=5.0, timeout=300.0)
    # the three panels render: two Bokeh canvases and a particle image
    wait_js(page, IMG_READY_JS)
    kymo0, spec0 = canvas_png(page, ".gv-kymo"), canvas_png(page, ".gv-spectrum")
    assert grey_std(kymo0) > 10 and grey_std(spec0) > 5
    img0 = page.evaluate(IMG_SRC_JS)

    # St' slider: one step right is 20 (1-2-5 grid), live
    assert text(page, ".gv-st") == "10"
    page.locator(".gv-st-slider .noUi-handle").first.focus()
    page.keyboard.press("ArrowRight")
    wait_js(page, f"{deep_text_js('.gv-st')} === '20'", timeout=10)
    wait_js(page, f"{IMG_SRC_JS} !== {json.dumps(img0)}", timeout=10)
    time.sleep(1.0)
    assert canvas_png(page, ".gv-kymo") != kymo0
    st = status(port)
    assert any(r["st"] == 20.0 for r in st["runs"])

    # pause: the simulated time stops
    page.locator(".gv-pause button").click()
    wait_js(page, f"{deep_text_js('.gv-status')} === 'paused'", timeout=10)
    t1 = text(page, ".gv-time")
    time.sleep(1.5)
    assert text(page, ".gv-time") == t1
    assert page.locator(".gv-pause button").inner_text().strip() == "Resume"

    # a bad run file uploaded: a message, and the app keeps working
    page.locator(".gv-upload input[type=file]").set_input_files(files=[{
        "name": "bad.h5", "mimeType": "application/x-hdf5", "buffer": b"not an HDF5 file"}])
    wait_js(page, f"({deep_text_js('.gv-alert')} || '').includes('could not open')",
            timeout=10)
    assert "not an HDF5 file" in text(page, ".gv-alert")
    page.locator(".gv-pause button").click()
    wait_js(page, f"parseFloat({deep_text_js('.gv-time')}) > {float(t1) + 1.0}", timeout=20)
    assert_all_local(page.requests, port)


def test_default_hydro_runs_and_closing_the_tab_frees_its_slot(server, page):
    port = server
    page.goto(f"http://127.0.0.1:{port}/")
    wait_running(page, t_min=1.0, timeout=120)
    runs = status(port)["runs"]
    from sim import SimParams
    assert any(r["hydro"] == SimParams().hydro and r["n"] == 30 for r in runs)
    wait_js(page, IMG_READY_JS)
    t0 = float(text(page, ".gv-time"))
    wait_js(page, f"parseFloat({deep_text_js('.gv-time')}) > {t0 + 1.0}", timeout=60)
    assert_all_local(page.requests, port)
    page.close()
    t_close = time.monotonic()
    while status(port)["running"] > 0 and time.monotonic() - t_close < 30:
        time.sleep(0.25)
    assert status(port)["running"] == 0


def test_browser_screenshot_command(tmp_path):
    """``granviz screenshot --browser``: a real screenshot of the served page.

    Run as its own process: Playwright's sync API cannot start inside the
    one this module's browser fixture holds open.
    """
    import subprocess
    import sys

    from PIL import Image

    out = tmp_path / "dash.png"
    res = subprocess.run([sys.executable, "-m", "granviz", "screenshot", "--browser",
                          "--preset", "b", "--hydro", "rpy", "--t-end", "40",
                          "--out", str(out), "--timeout", "120"],
                         capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "wrote" in res.stdout
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    assert img.shape == (800, 1280, 3)
    colour = (img.max(-1) - img.min(-1)) > 40
    body = img[130:700]
    # kymograph (grey), particles (viridis), spectrum (a blue line) side by side
    kymo, part, spec = body[:, 370:590], body[:, 690:890], body[:, 960:1230]
    assert np.mean(kymo.max(-1) < 150) > 0.02 and not colour[130:700, 370:590].any(axis=0).all()
    assert colour[130:700, 690:890].sum() > 500
    assert (np.abs(spec - np.array([31, 119, 180])).sum(-1) < 60).sum() > 100
    # the header bar (dark blue) is there: the template rendered
    assert np.abs(img[8, 1000] - np.array([31, 78, 121])).sum() < 30
