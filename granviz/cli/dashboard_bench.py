"""Measure the live dashboard: update rate, simulation speed, slider latency.

``python -m granviz.cli.dashboard_bench [--hydro sd] [--n 30 | --preset b1280] [--seconds 10]`` starts
``granviz serve`` in a subprocess on a free port, opens the dashboard in
headless Chromium (Playwright) and reports

- **update rate**: how often the simulated-time readout and the particle
  image change on the page, per second (counted in the page by
  MutationObservers, which cost the page nothing between changes);
- **display lag**: simulated time shown on the page against the server's
  newest snapshot (``/granviz/status``), converted to wall seconds;
- **simulation speed in the dashboard**: the worker's steps/s from
  ``/granviz/status``, against **stand-alone** ``Simulation.step`` over the
  same steps (replayed from a run file saved just before the window) in a
  fresh process without a server, right after the window;
- **slider latency**: from a key press on the St' slider to the new St'
  readout on the page, and to the next particle image after it.

``python -m granviz.cli.dashboard_bench --memory [--tabs 2] [--seconds 60]`` measures the
server's resident memory instead: with no tab open, with ``--tabs`` tabs of
the default run (until their history is full), and after closing them
(:func:`tab_memory`).

The browser helpers live in :mod:`granviz.cli.browser`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from granviz.cli.browser import (DEEP_JS, IMG_SRC_JS, deep_text_js, free_port, launch_browser,
                      start_server, status, stop_server)

def replay_rate(run_file, k_start, k_end, sample_every):
    """Steps/s of a bare ``Simulation.step`` loop over steps ``k_start..k_end``.

    From the checkpoint of ``run_file`` (saved by the dashboard just before
    its measured window) the loop steps untimed to step ``k_start`` (where
    the window began), then times the steps to ``k_end`` (where it ended).
    The run is deterministic, so these are the very steps, through the very
    configurations, that the dashboard timed: the per-step cost depends on
    the configuration (clusters bring more lubrication pairs and
    collisions), which a window of other steps would add as noise.

    It steps in chunks of 100 samples (``100 * sample_every`` steps, one
    compiled call each) and samples nothing: the fastest way to run the
    simulation, which the dashboard's worker (every sample recorded, rows
    computed, the page served) is held against. A throw-away simulation
    takes the first steps, so that loading the compiled kernels is not timed.

    Returns
    -------
    (float, sim.Simulation)
        Steps per second, and the simulation at step ``k_end``.
    """
    from granviz.runs.runfile import open_run
    from sim import Simulation

    with open_run(run_file) as rf:
        p, ck = rf.params, rf.checkpoint
    Simulation.from_state(p, ck).step(5)
    s = Simulation.from_state(p, ck)
    k_start, k_end, m = int(k_start), int(k_end), 100 * int(sample_every)
    if not s.step_count <= k_start <= k_end:
        raise ValueError(f"need checkpoint step {s.step_count} <= k_start {k_start} "
                         f"<= k_end {k_end}")
    while s.step_count < k_start:
        s.step(min(m, k_start - s.step_count))
    t0 = time.perf_counter()
    while s.step_count < k_end:
        s.step(min(m, k_end - s.step_count))
    return (k_end - k_start) / max(time.perf_counter() - t0, 1e-9), s


def standalone_rate(run_file, k_start, k_end, sample_every):
    """:func:`replay_rate` in a fresh process (one BLAS thread): steps/s."""
    code = ("import sys\n"
            "from granviz.cli.dashboard_bench import replay_rate\n"
            "print(replay_rate(sys.argv[1], *map(int, sys.argv[2:5]))[0])\n")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code, os.fspath(run_file), str(int(k_start)),
                          str(int(k_end)), str(int(sample_every))],
                         capture_output=True, text=True, env=env, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def runner_rate(run_file, seconds, steps_per_s_guess):
    """Steps/s of ``granviz run --resume`` continuing ``run_file`` for ~``seconds``.

    The stand-alone run as a user runs it: the same sampling every 0.3 a/U0
    as the dashboard's worker, plus writing the run file.
    """
    code = (
        "import sys, json\n"
        "from granviz.runs.runfile import open_run\n"
        "from granviz.runs.runner import run_to_file\n"
        "with open_run(sys.argv[1]) as rf: t0, dt = rf.checkpoint_time, rf.params.dt\n"
        "r = run_to_file(None, t0 + float(sys.argv[2]) * dt, sys.argv[1], resume=True,\n"
        "                progress=False)\n"
        "print(json.dumps({'steps': r.steps_this_call, 'wall': r.wall_time}))\n")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", code, os.fspath(run_file),
                          str(int(seconds * steps_per_s_guess))],
                         capture_output=True, text=True, env=env)
    if out.returncode != 0:
        # e.g. the dashboard's history cap dropped the first samples: such a
        # file cannot be resumed
        return float("nan")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return r["steps"] / r["wall"]


POLL_JS = """
async (ms) => {
  // MutationObservers on the readouts' and the particle panel's shadow roots:
  // the page does work only when the dashboard changes it (a poll timer that
  // searched the shadow DOM every few ms cost the page measurable CPU)
  const t0 = performance.now();
  const rHost = window.__gvDeep('.gv-readouts'), pHost = window.__gvDeep('.gv-particles');
  const rRoot = rHost.shadowRoot || rHost, pRoot = pHost.shadowRoot || pHost;
  let lastT = null, lastImg = null, nT = 0, nImg = 0;
  const times = [];
  const check = () => {
    const e = rRoot.querySelector('.gv-time');
    const t = e ? e.textContent.trim() : null;
    if (t !== lastT) { nT += 1; lastT = t; times.push([performance.now() - t0, parseFloat(t)]); }
    const im = pRoot.querySelector('img');
    const src = im ? im.getAttribute('src') : null;
    if (src !== lastImg) { nImg += 1; lastImg = src; }
  };
  check();
  const obs = new MutationObserver(check);
  for (const root of [rRoot, pRoot]) {
    obs.observe(root, {subtree: true, childList: true, characterData: true, attributes: true});
  }
  await new Promise(r => setTimeout(r, ms));
  obs.disconnect();
  return {nT: nT, nImg: nImg, seconds: (performance.now() - t0) / 1000, times: times};
}
"""


def _paused(page, want, timeout=20.0):
    """Click Pause/Resume until the status readout says ``want``."""
    state = "paused" if want else "running"
    page.locator(".gv-pause button").click()
    page.wait_for_function(f"{deep_text_js('.gv-status')} === '{state}'",
                           timeout=int(timeout * 1000))


def measure(hydro="sd", n=30, st=10.0, seconds=8.0, rounds=3, n_latency=5, port=None,
            max_sims=2, verbose=True, preset=None):
    """Run the whole measurement; returns a dict of numbers (see module docstring).

    ``preset`` (a name of ``sim.PRESETS``, e.g. the long pipe "b1280") runs
    that preset instead of ``n`` and ``st`` in the paper's cell.

    Each round: pause, save the run (the state at the start of the window),
    resume; the dashboard runs for ``seconds`` with the page open (update
    rate and simulation speed measured); pause; a fresh process replays
    exactly the steps of that window from the saved state, timed
    (:func:`standalone_rate`); resume. A round's ratio compares the same
    steps run both ways, close together in time, which cancels both the
    configuration's cost and most of the drift of a shared machine's load.
    """
    from playwright.sync_api import sync_playwright

    from sim import SimParams

    def say(*a):
        if verbose:
            print(*a, flush=True)

    from app.choices import resolve_hydro

    # a level, or a menu entry such as 'auto' (the settings it picks)
    if preset is not None:
        params = resolve_hydro(SimParams.preset(preset), hydro)
        n, st = params.n, params.st
        query = f"preset={preset}&hydro={hydro}"
    else:
        params = resolve_hydro(SimParams(st=st, n=n), hydro)
        query = f"hydro={hydro}&n={n}&st={st}"
    out = {"hydro": hydro, "n": n, "st": st, "preset": preset, "box": list(params.box),
           "rounds": []}
    port = port or free_port()
    tmp = tempfile.mkdtemp(prefix="granviz-measure-")
    srv = start_server(port, max_sims=max_sims, run_dir=tmp)
    try:
        with sync_playwright() as pw:
            browser = launch_browser(pw)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.add_init_script(DEEP_JS)
            page.goto(f"http://127.0.0.1:{port}/?{query}")
            page.wait_for_function(f"{deep_text_js('.gv-status')} === 'running'",
                                   timeout=120000)
            page.wait_for_function(f"parseFloat({deep_text_js('.gv-time')}) > 0",
                                   timeout=120000)
            time.sleep(2.0)
            sample_every = max(1, round(0.3 / params.dt))

            def save(path):
                page.locator(".gv-save-path input").fill(path)
                page.locator(".gv-save-path input").press("Enter")
                time.sleep(0.3)
                page.locator(".gv-save button").click()
                page.wait_for_function(
                    f"({deep_text_js('.gv-alert')} || '').includes({json.dumps(path)})",
                    timeout=60000)

            for r in range(rounds):
                # the state just before the window: the stand-alone loop
                # replays the window's own steps from it
                _paused(page, True)
                path = os.path.join(tmp, f"round{r}.h5")
                save(path)
                _paused(page, False)
                time.sleep(0.5)
                st0, w0 = status(port), time.monotonic()
                res = page.evaluate(POLL_JS, int(seconds * 1000))
                st1, w1 = status(port), time.monotonic()
                _paused(page, True)
                k_start = round(st0["runs"][0]["time"] / params.dt)
                k_end = round(st1["runs"][0]["time"] / params.dt)
                dt_w = w1 - w0
                rate = (k_end - k_start) / dt_w
                t0s, t1s = st0["thread_times_s"], st1["thread_times_s"]
                cpu = {k: (t1s[k][0] - v[0]) / dt_w for k, v in t0s.items() if k in t1s}
                sim_wait = ((t1s["granviz-sim"][1] - t0s["granviz-sim"][1]) / dt_w
                            if "granviz-sim" in t0s and "granviz-sim" in t1s else float("nan"))
                alone = standalone_rate(path, k_start, k_end, sample_every)
                runner = runner_rate(path, seconds, alone)
                _paused(page, False)
                rd = {"dashboard_steps_per_s": rate, "standalone_steps_per_s": alone,
                      "dashboard_a_per_s": rate * params.dt,
                      "runner_steps_per_s": runner, "ratio": rate / alone,
                      "ratio_to_runner": rate / runner,
                      "update_hz_time": res["nT"] / res["seconds"],
                      "update_hz_image": res["nImg"] / res["seconds"],
                      "server_thread_cores": {k: round(v, 3) for k, v in cpu.items() if v > 0.005},
                      "sim_runqueue_wait": sim_wait,
                      "sim_sleeping": 1.0 - cpu.get("granviz-sim", 0.0) - sim_wait}
                out["rounds"].append(rd)
                say(f"round {r + 1}: dashboard {rate:.0f} steps/s, stand-alone {alone:.0f} "
                    f"steps/s (ratio {rd['ratio']:.2f}), granviz run --resume {runner:.0f} "
                    f"steps/s (ratio {rd['ratio_to_runner']:.2f}); on screen: time readout "
                    f"{rd['update_hz_time']:.1f} Hz, particle image "
                    f"{rd['update_hz_image']:.1f} Hz; server threads (cores): "
                    f"{rd['server_thread_cores']}; sim thread waiting for a CPU "
                    f"{sim_wait:.0%}, sleeping (GIL, locks) {rd['sim_sleeping']:.0%} of the time")
                time.sleep(1.0)
            for key in ("ratio", "ratio_to_runner", "update_hz_time", "update_hz_image",
                        "dashboard_steps_per_s", "dashboard_a_per_s", "standalone_steps_per_s",
                        "runner_steps_per_s"):
                vals = [rd[key] for rd in out["rounds"] if rd[key] == rd[key]]
                out[key] = statistics.median(vals) if vals else float("nan")

            # display lag: page time against the server's newest time
            lags = []
            for _ in range(5):
                s_time = status(port)["runs"][0]["time"]
                p_time = float(page.evaluate(deep_text_js(".gv-time")))
                tps = out["dashboard_steps_per_s"] * params.dt
                lags.append(max(0.0, (s_time - p_time) / tps) if tps > 0 else float("nan"))
                time.sleep(0.3)
            out["display_lag_s"] = statistics.median(lags)

            # slider latency
            lat_text, lat_img = [], []
            handle = page.locator(".gv-st-slider .noUi-handle").first
            for k in range(n_latency):
                before = page.evaluate(deep_text_js(".gv-st"))
                img_before = page.evaluate(IMG_SRC_JS)
                handle.focus()
                key = "ArrowRight" if k % 2 == 0 else "ArrowLeft"
                t0 = time.perf_counter()
                page.keyboard.press(key)
                page.wait_for_function(
                    f"{deep_text_js('.gv-st')} !== {json.dumps(before)}", timeout=10000,
                    polling="raf")
                lat_text.append(time.perf_counter() - t0)
                page.wait_for_function(f"{IMG_SRC_JS} !== {json.dumps(img_before)}",
                                       timeout=10000, polling="raf")
                lat_img.append(time.perf_counter() - t0)
                time.sleep(0.7)
            out["slider_latency_readout_s"] = {"median": statistics.median(lat_text),
                                               "max": max(lat_text)}
            out["slider_latency_image_s"] = {"median": statistics.median(lat_img),
                                             "max": max(lat_img)}
            browser.close()
    finally:
        stop_server(srv)
        shutil.rmtree(tmp, ignore_errors=True)
    say(f"median of {rounds} rounds: dashboard / stand-alone = {out['ratio']:.2f} "
        f"(range {min(r['ratio'] for r in out['rounds']):.2f}-"
        f"{max(r['ratio'] for r in out['rounds']):.2f}), "
        f"dashboard / granviz run = {out['ratio_to_runner']:.2f}; simulation "
        f"{out['dashboard_a_per_s']:.1f} a/U0 per wall s in the dashboard; updates "
        f"{out['update_hz_time']:.1f} Hz (readout), {out['update_hz_image']:.1f} Hz (image); "
        f"display lag {out['display_lag_s']:.2f} s")
    say(f"slider -> St' readout: median {out['slider_latency_readout_s']['median']:.3f} s, "
        f"max {out['slider_latency_readout_s']['max']:.3f} s; -> next particle image: "
        f"median {out['slider_latency_image_s']['median']:.3f} s, "
        f"max {out['slider_latency_image_s']['max']:.3f} s")
    return out


def tab_memory(url="/", tabs=2, seconds=60.0, port=None, verbose=True):
    """Resident memory of ``granviz serve`` without tabs, with ``tabs`` running, after.

    One tab is opened and closed first, so that the libraries every tab
    loads (numba kernels, VTK, Bokeh) are in the baseline. Then ``tabs``
    tabs of ``url`` run for ``seconds`` (or until their history is full),
    and are closed again. RSS from ``/granviz/status`` (``/proc``).

    Returns
    -------
    dict
        ``rss_no_tab_mb``, ``rss_tabs_mb``, ``rss_after_mb``, ``per_tab_mb``,
        ``history_mb`` (each tab's history arrays) and ``n_samples``.
    """
    from playwright.sync_api import sync_playwright

    def say(*a):
        if verbose:
            print(*a, flush=True)

    def settled():
        t0 = time.monotonic()
        while status(port, timeout=30)["running"] > 0 and time.monotonic() - t0 < 60:
            time.sleep(0.2)
        time.sleep(2.0)  # the server releases memory 1 s after a session ends
        return status(port, timeout=30)["rss_mb"]

    def open_tab(browser):
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.add_init_script(DEEP_JS)
        page.goto(f"http://127.0.0.1:{port}{url}")
        page.wait_for_function(f"{deep_text_js('.gv-status')} === 'running'", timeout=120000)
        return page

    port = port or free_port()
    srv = start_server(port, max_sims=tabs)
    out = {"url": url, "tabs": tabs}
    try:
        with sync_playwright() as pw:
            browser = launch_browser(pw)
            open_tab(browser).close()
            out["rss_no_tab_mb"] = settled()
            pages = [open_tab(browser) for _ in range(tabs)]
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                runs = status(port, timeout=30)["runs"]
                if runs and all(r["n_samples"] > 2 ** 17 for r in runs):
                    break
                time.sleep(1.0)
            st = status(port, timeout=30)
            out["rss_tabs_mb"] = st["rss_mb"]
            out["history_mb"] = [r["history_mb"] for r in st["runs"]]
            out["n_samples"] = [r["n_samples"] for r in st["runs"]]
            for p in pages:
                p.close()
            out["rss_after_mb"] = settled()
            browser.close()
    finally:
        stop_server(srv)
    out["per_tab_mb"] = (out["rss_tabs_mb"] - out["rss_no_tab_mb"]) / tabs
    say(f"granviz serve RSS: {out['rss_no_tab_mb']:.0f} MB with no tab open (one opened and "
        f"closed before), {out['rss_tabs_mb']:.0f} MB with {tabs} tabs of {url} "
        f"(samples {out['n_samples']}), {out['rss_after_mb']:.0f} MB after closing them: "
        f"{out['per_tab_mb']:.0f} MB per tab, of which history "
        + ", ".join(f"{h:.0f}" for h in out["history_mb"]) + " MB")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hydro", default=None,
                    help="hydrodynamic level or dashboard menu entry, e.g. auto "
                         "(default: SimParams' level)")
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--preset", default=None,
                    help="run this preset of sim.PRESETS (e.g. b1280, the long pipe) "
                         "instead of --n and --st in the paper's cell")
    ap.add_argument("--st", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=8.0, help="length of a window, s")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    ap.add_argument("--memory", action="store_true",
                    help="measure the server's memory per tab instead (--tabs tabs of the "
                         "default run for --seconds, or until their history is full)")
    ap.add_argument("--tabs", type=int, default=2)
    a = ap.parse_args(argv)
    import sim
    from sim import SimParams
    if a.preset is not None and a.preset not in sim.PRESETS:
        ap.error(f"--preset must be one of {', '.join(sorted(sim.PRESETS))}, got {a.preset!r}")
    if a.memory:
        q = [f"{k}={v}" for k, v in (("preset", a.preset), ("hydro", a.hydro)) if v is not None]
        url = "/" + ("?" + "&".join(q) if q else "")
        res = tab_memory(url, tabs=a.tabs, seconds=a.seconds)
    else:
        hydro = a.hydro or SimParams().hydro
        res = measure(hydro=hydro, n=a.n, st=a.st, seconds=a.seconds, rounds=a.rounds,
                      preset=a.preset)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
