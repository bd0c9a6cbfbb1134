"""Serving the dashboard: one Panel server, one :class:`app.dashboard.Dashboard` per tab.

Offline by construction: Panel's resource mode is ``server`` (every script
and style sheet comes from this server's ``/static`` routes), and the Fast
design's only external resource, a Google Fonts style sheet, is removed
(:func:`local_fast_design`): the page uses the browser's sans-serif font.
Nothing is fetched from outside the server.

Routes: ``/`` the dashboard; ``/granviz/status`` a JSON summary (slots in
use, each run's time and steps/s) for monitoring and tests.

Sessions: Bokeh discards a session a few seconds after its tab closed
(``unused_session_lifetime_ms``); Panel then calls the dashboard's
``on_session_destroyed`` hook, which stops and joins its two threads and so
frees its simulation slot.
"""

from __future__ import annotations

import json

import panel as pn

from .session import SimSlots

__all__ = ["make_app", "serve", "local_fast_design", "StatusHandler"]

#: Bokeh server settings: check for closed tabs every second and discard a
#: session 5 s after its last connection closed (long enough for a slow
#: first page load to connect its websocket).
CHECK_UNUSED_MS = 1000
UNUSED_LIFETIME_MS = 5000

#: Largest websocket message, hence largest uploaded run file, bytes.
UPLOAD_LIMIT_BYTES = 256 * 1024 * 1024

_DESIGN = None


def local_fast_design():
    """Panel's Fast design without its Google Fonts style sheet.

    The subclass keeps every other resource of :class:`panel.theme.Fast`;
    its own JS module is named by its bundled path (a relative name would be
    looked up under the subclass's name and not found).
    """
    global _DESIGN
    if _DESIGN is None:
        from panel.io.resources import CDN_DIST
        from panel.theme import Fast

        res = {k: v for k, v in Fast._resources.items() if k != "font"}
        mods = dict(res.get("js_modules", {}))
        if "fast-design" in mods and "//" not in mods["fast-design"]:
            mods["fast-design"] = f"{CDN_DIST}bundled/fast/{mods['fast-design']}"
        res["js_modules"] = mods
        _DESIGN = type("LocalFast", (Fast,), {"_resources": res,
                                              "__doc__": "Fast design, no web fonts."})
    return _DESIGN


def thread_times():
    """Per thread of this process: seconds on a CPU and waiting for one.

    From ``/proc/self/task/<tid>/schedstat`` (Linux; an empty dict
    elsewhere): ``{name: [run_s, runqueue_wait_s]}``. Wall time minus both
    is time the thread slept: blocked on the GIL, a lock or a timer. This
    tells a simulation starved of CPU (runqueue wait) from one held up by
    the other threads of the server (sleep).
    """
    import threading

    out = {}
    for t in threading.enumerate():
        try:
            with open(f"/proc/self/task/{t.native_id}/schedstat") as fh:
                run_ns, wait_ns = (int(x) for x in fh.read().split()[:2])
        except (OSError, AttributeError, TypeError, ValueError):
            continue
        r = out.setdefault(t.name, [0.0, 0.0])
        r[0] += run_ns * 1e-9
        r[1] += wait_ns * 1e-9
    return out


def _status_handler_class():
    from tornado.web import RequestHandler

    class StatusHandler(RequestHandler):
        """GET: JSON of :meth:`app.session.SimSlots.status`."""

        def initialize(self, slots):
            self.slots = slots

        def get(self):
            self.set_header("Content-Type", "application/json")
            self.set_header("Cache-Control", "no-store")
            st = self.slots.status()
            st["thread_times_s"] = thread_times()
            self.write(json.dumps(st, default=float))

    return StatusHandler


StatusHandler = None  # set on first use (tornado imported lazily)


def make_app(slots, base_params=None, period_ms=200, max_fps=6.0, run_dir=None, history=None):
    """The Panel app function: builds one Dashboard per session.

    Parameters
    ----------
    slots : app.session.SimSlots
    base_params : sim.SimParams, optional
        Defaults of a new tab (before URL arguments).
    period_ms : int
        Period of the dashboard's periodic callback, ms.
    max_fps : float
        Most particle images per second per tab.
    run_dir : str, optional
        Directory run files are saved to and opened from (see
        :class:`app.dashboard.Dashboard`).
    history : int, optional
        Samples each tab keeps in memory (see :class:`app.dashboard.Dashboard`).
    """
    from .dashboard import Dashboard

    def app():
        args = dict(pn.state.session_args or {})
        dash = Dashboard(slots=slots, args=args, base_params=base_params,
                         period_ms=period_ms, max_fps=max_fps, run_dir=run_dir,
                         history=history)
        return dash.servable()

    return app


def serve(port=5006, address="127.0.0.1", max_sims=None, *, show=False, threaded=False,
          websocket_origin=None, base_params=None, period_ms=200, max_fps=6.0,
          run_dir=None, history=None, verbose=True):
    """Serve the dashboard.

    Parameters
    ----------
    port : int
        TCP port (default 5006; 0 picks a free one).
    address : str
        Interface to listen on (default 127.0.0.1: this machine only).
    max_sims : int, optional
        Most simulations running at once (default: the number of cores).
    show : bool
        Open a browser tab.
    threaded : bool
        Run the server in a background thread and return it (tests, the
        browser screenshot); otherwise block until interrupted.
    websocket_origin : list of str, optional
        Extra ``host[:port]`` origins allowed to connect (needed when
        serving on another interface and browsing to its name).
    base_params : sim.SimParams, optional
        Defaults of a new tab.
    period_ms, max_fps
        See :func:`make_app`.
    run_dir : str, optional
        Directory the dashboards save run files to and open them from
        (default: the current directory); paths leading out are refused.
    history : int, optional
        Samples each tab keeps in memory (default 2**17).
    verbose : bool
        Print the address.

    Returns
    -------
    (server, slots)
        The Panel/Bokeh server (a StoppableThread when ``threaded``; call
        ``.stop()``) and the :class:`app.session.SimSlots`.
    """
    global StatusHandler
    if StatusHandler is None:
        StatusHandler = _status_handler_class()
    slots = SimSlots(max_sims)
    origins = list(websocket_origin or [])
    if port:
        origins += [f"127.0.0.1:{port}", f"localhost:{port}"]
        if address not in ("127.0.0.1", "localhost", "0.0.0.0", "::", ""):
            origins.append(f"{address}:{port}")
    import os

    run_dir = os.path.realpath(os.getcwd() if run_dir is None else os.fspath(run_dir))
    if not os.path.isdir(run_dir):
        raise ValueError(f"run_dir {run_dir} is not a directory")
    pn.extension(design=local_fast_design())
    pn.config.design = local_fast_design()
    server = pn.serve(
        make_app(slots, base_params, period_ms, max_fps, run_dir, history),
        port=port, address=address, show=show, threaded=threaded, start=True,
        title="granviz", verbose=verbose,
        websocket_origin=origins or None,
        extra_patterns=[(r"/granviz/status", StatusHandler, {"slots": slots})],
        check_unused_sessions_milliseconds=CHECK_UNUSED_MS,
        unused_session_lifetime_milliseconds=UNUSED_LIFETIME_MS,
        # uploads of run files travel over the websocket (Bokeh's default
        # limit is 20 MB)
        websocket_max_message_size=UPLOAD_LIMIT_BYTES,
    )
    return server, slots
