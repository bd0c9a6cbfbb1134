"""Memory of ``granviz serve`` over 100 tabs opened and closed.

A real server and a real headless Chromium: 100 times a tab opens, its
simulation runs (the page shows its status), and the tab closes, three tabs
in flight at a time. After the first 10 and after all 100, once every
session was discarded and its simulation slot freed, the server's resident
memory (``/granviz/status``, from ``/proc``) may have grown by at most
:data:`MAX_GROWTH_MB`.
"""

import time

import pytest

from granviz.cli.browser import (DEEP_JS, deep_text_js, free_port, launch_browser,
                         start_server, status, stop_server)

CYCLES = 100
BASELINE_AFTER = 10
IN_FLIGHT = 3
#: The growth allowed from the level after the first 10 tabs, MB. The target
#: is 300 MB; measured with this test: +20 and +41 MB (two runs), and +269 MB
#: with the server's memory release after a session (app.server) disabled,
#: so 150 MB still tells the two apart.
MAX_GROWTH_MB = 150.0
#: A cheap run per tab (4 spheres, no hydrodynamics, 10 a/U0 per s) with all
#: of a tab's parts: simulation, recorder, render and analysis threads, the
#: Bokeh document, the history.
URL = "/?hydro=none&n=4&speed=10"


def settled_rss(port, timeout=60.0):
    """RSS once no session holds a simulation and the release timer ran."""
    t0 = time.monotonic()
    while status(port)["running"] > 0:
        assert time.monotonic() - t0 < timeout, "closed tabs kept their simulation slots"
        time.sleep(0.2)
    time.sleep(2.0)  # the release runs 1 s after a session is destroyed
    return status(port)["rss_mb"]


@pytest.mark.timeout(600)
def test_100_tabs_opened_and_closed_keep_rss_level():
    from playwright.sync_api import sync_playwright

    port = free_port()
    proc = start_server(port, max_sims=2 * IN_FLIGHT + 2)
    try:
        with sync_playwright() as pw:
            browser = launch_browser(pw)
            ctx = browser.new_context(viewport={"width": 1024, "height": 768})
            ctx.add_init_script(DEEP_JS)
            baseline = None
            done = 0
            while done < CYCLES:
                pages = []
                target = BASELINE_AFTER if baseline is None else CYCLES
                for _ in range(min(IN_FLIGHT, target - done)):
                    pg = ctx.new_page()
                    pg.goto(f"http://127.0.0.1:{port}{URL}", wait_until="commit")
                    pages.append(pg)
                for pg in pages:
                    pg.wait_for_function(f"{deep_text_js('.gv-status')} === 'running'",
                                         timeout=90000, polling=100)
                    pg.close()
                done += len(pages)
                if baseline is None and done == BASELINE_AFTER:
                    baseline = settled_rss(port)
            browser.close()
        final = settled_rss(port)
        print(f"RSS {baseline:.0f} MB after {BASELINE_AFTER} tabs, {final:.0f} MB after {CYCLES}")
    finally:
        stop_server(proc)
    assert baseline is not None and final is not None
    assert final - baseline <= MAX_GROWTH_MB, (
        f"RSS {baseline:.0f} MB after {BASELINE_AFTER} tabs, {final:.0f} MB after {CYCLES}")
