"""The dashboard's layout in headless Chromium at three window sizes.

At 1024 x 768, 1280 x 800 and 1920 x 1080: no two text boxes of the header
(the title, the readouts) and the panel titles overlap; no panel title is
clipped (each lies inside its own canvas or panel and inside the window's
width); and no two texts drawn into a plot's canvas (title, axis labels,
tick labels, colour bar) overlap. Bokeh draws its texts into canvases, so
their boxes are recorded where they are drawn (``CANVAS_TEXT_JS``).

Two pages: a replay of a run file that ends at t = 12000 a/U0 (time labels
of five digits, where the kymograph's ticks used to run together, and a
spectrum of 16384 samples, whose title used to be clipped), and the live
default run (the ``auto`` settings give the longest readouts line).
"""

import itertools

import pytest

from granviz.cli.browser import (CANVAS_TEXT_JS, DEEP_JS, LAYOUT_BOXES_JS,
                         deep_text_js, free_port, start_server, stop_server)

VIEWPORTS = [(1024, 768), (1280, 800), (1920, 1080)]

#: Boxes may share this much (CSS px) in both directions without counting as
#: overlapping: Bokeh draws a log axis' exponent as its own text, touching the
#: base "10" (measured: 1 px apart, never overlapping).
TOUCH = 0.5

#: The texts whose panel decides their place: titles of the three panels and
#: the page header.
TITLES = {"gv-kymo": "density along z", "gv-spectrum": "spectrum",
          "gv-particles": "particles", "header": "granviz"}


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    from granviz.runs.runner import run_to_file
    from sim import SimParams

    run_dir = tmp_path_factory.mktemp("layout")
    # rpy at dt 0.3: 40 000 steps in a few seconds; its kymograph has waves
    run_to_file(SimParams.preset("b").replace(hydro="rpy", dt=0.3), 12000.0,
                run_dir / "long.h5", progress=False)
    port = free_port()
    proc = start_server(port, max_sims=2, run_dir=run_dir)
    yield port
    stop_server(proc)


def overlap(a, b):
    return (min(a[2], b[2]) - max(a[0], b[0]) > TOUCH
            and min(a[3], b[3]) - max(a[1], b[1]) > TOUCH)


def inside(box, clip):
    return (box[0] >= clip[0] - TOUCH and box[1] >= clip[1] - TOUCH
            and box[2] <= clip[2] + TOUCH and box[3] <= clip[3] + TOUCH)


def layout_problems(res):
    """Every overlap and clipped title in a :data:`LAYOUT_BOXES_JS` result."""
    texts, width = res["texts"], res["width"]
    problems = []
    heads = [t for t in texts if t["group"] in ("header", "gv-readouts")
             or TITLES.get(t["group"], "\0") in t["text"]]
    for a, b in itertools.combinations(heads, 2):
        if overlap(a["box"], b["box"]):
            problems.append(f"{a['text']!r} overlaps {b['text']!r}")
    for t in heads:
        if not inside(t["box"], t["clip"]) or t["box"][2] > width + TOUCH:
            problems.append(f"{t['text']!r} is clipped: {t['box']} outside {t['clip']} "
                            f"or the window's width {width}")
    for g in ("gv-kymo", "gv-spectrum"):
        drawn = [t for t in texts if t["group"] == g]
        for a, b in itertools.combinations(drawn, 2):
            if overlap(a["box"], b["box"]):
                problems.append(f"{g}: {a['text']!r} overlaps {b['text']!r}")
    return problems


def texts_ready(pg, group_titles):
    """Wait until every panel has drawn its title (and the plots their ticks)."""
    res = None
    for _ in range(240):
        res = pg.evaluate(LAYOUT_BOXES_JS)
        have = {(t["group"], t["text"]) for t in res["texts"]}
        if all(any(g == hg and title in ht for hg, ht in have)
               for g, title in group_titles.items()):
            return res
        pg.wait_for_timeout(250)
    raise AssertionError(f"panels not drawn: {sorted({t['text'] for t in res['texts']})}")


def check_sizes(pg, want_titles, also=()):
    for w, h in VIEWPORTS:
        pg.set_viewport_size({"width": w, "height": h})
        pg.wait_for_timeout(1500)  # Bokeh repaints on resize
        res = texts_ready(pg, want_titles)
        problems = layout_problems(res)
        assert not problems, f"at {w} x {h}: " + "; ".join(problems)
        for check in also:
            check(res, w)


def kymo_ticks(res, w):
    """The kymograph's time ticks are there, several, and past 10**4."""
    ticks = [float(t["text"]) for t in res["texts"] if t["group"] == "gv-kymo"
             and t["text"].isdigit() and t["box"][1] > _frame_bottom(res)]
    assert len(ticks) >= 2 and min(ticks) > 1e4, f"at width {w}: time ticks {ticks}"


def _frame_bottom(res):
    # the time labels are the texts below the z axis' lowest label: the "0" in
    # the column of the z axis' "10" (the colour bar may have a "0" of its own,
    # a little higher, when its ticks are whole numbers)
    kymo = [t for t in res["texts"] if t["group"] == "gv-kymo"]
    right = next((t["box"][2] for t in kymo if t["text"] == "10"), None)
    zs = [t["box"][3] for t in kymo if t["text"] == "0"
          and (right is None or abs(t["box"][2] - right) < 1.0)]
    return min(zs)


def new_page(browser):
    pg = browser.new_page(viewport={"width": 1280, "height": 800})
    pg.add_init_script(DEEP_JS)
    pg.add_init_script(CANVAS_TEXT_JS)
    return pg


def test_replay_at_large_t_has_no_overlap_clipping_or_colliding_ticks(served, browser):
    pg = new_page(browser)
    try:
        pg.goto(f"http://127.0.0.1:{served}/?run=long.h5")
        pg.wait_for_function(f"{deep_text_js('.gv-status')} === 'replay'", timeout=90000)
        check_sizes(pg, {"gv-kymo": TITLES["gv-kymo"], "gv-spectrum": "16384 samples"},
                    also=[kymo_ticks])
    finally:
        pg.close()


def test_live_default_run_has_no_overlap_or_clipping(served, browser):
    pg = new_page(browser)
    try:
        pg.goto(f"http://127.0.0.1:{served}/")
        pg.wait_for_function(f"{deep_text_js('.gv-status')} === 'running' && "
                             f"{deep_text_js('.gv-hydro-u')}.includes('r_lub')", timeout=120000)
        check_sizes(pg, {"gv-kymo": TITLES["gv-kymo"], "gv-spectrum": "spectrum"})
    finally:
        pg.close()


def test_long_pipe_fits_beside_the_other_panels_and_the_restitution_menu_restarts(served,
                                                                                    browser):
    """The Lz = 1280 preset at 1280 x 800: its particle columns, the kymograph
    and the spectrum side by side without overlap or clipping, the event-cap
    count in the header; then the restitution menu restarts the run 'wet'."""
    from granviz.cli.browser import status
    from granviz.render.particles import picture_size

    from app.widgets import PARTICLE_MAX_WIDTH, PARTICLE_SIZE

    pg = new_page(browser)
    try:
        pg.goto(f"http://127.0.0.1:{served}/?preset=b1280&hydro=rpy")
        pg.wait_for_function(f"{deep_text_js('.gv-status')} === 'running' && "
                             f"{deep_text_js('.gv-n')} === '480'", timeout=120000)
        w = picture_size((6.0, 2.0, 1280.0), PARTICLE_SIZE[1], PARTICLE_SIZE[0],
                         PARTICLE_MAX_WIDTH)[0]
        pg.wait_for_function(f"(() => {{ const i = window.__gvDeep('.gv-particles', 'img'); "
                             f"return i !== null && i.getAttribute('width') === '{w}'; }})()",
                             timeout=120000)
        assert pg.evaluate(deep_text_js(".gv-cap")) == "0"
        res = texts_ready(pg, {"gv-kymo": TITLES["gv-kymo"], "gv-spectrum": "spectrum"})
        assert not layout_problems(res)
        # one row: kymograph, particles, spectrum left to right, their tops level
        kymo = next(t["clip"] for t in res["texts"] if t["group"] == "gv-kymo")
        spec = next(t["clip"] for t in res["texts"] if t["group"] == "gv-spectrum")
        parts = pg.evaluate("(() => { const r = window.__gvDeep('.gv-particles')"
                            ".getBoundingClientRect(); return [r.left, r.top, r.right, "
                            "r.bottom]; })()")
        assert kymo[2] <= parts[0] + TOUCH and parts[2] <= spec[0] + TOUCH, (kymo, parts, spec)
        assert abs(spec[1] - kymo[1]) < 5 and parts[2] - parts[0] >= w
        assert spec[2] <= res["width"]
        # the restitution menu: a new run with the wet rule, on the server
        pg.locator(".gv-restitution select").select_option("wet")
        for _ in range(240):
            runs = status(served)["runs"]
            if runs and runs[0]["restitution"] == "wet" and runs[0]["n"] == 480:
                break
            pg.wait_for_timeout(250)
        assert runs[0]["restitution"] == "wet" and runs[0]["event_cap_hits"] == 0
    finally:
        pg.close()
