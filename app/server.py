"""Serving the dashboard: one Panel server, one :class:`app.dashboard.Dashboard` per tab.

Offline by construction: Panel's resource mode is ``server`` (every script
and style sheet comes from this server's ``/static`` routes), and the Fast
design's only external resource, a Google Fonts style sheet, is removed
(:func:`local_fast_design`): the page uses the browser's sans-serif font.
Nothing is fetched from outside the server.

The phase-diagram panel shows ``phase_diagram`` (default: the
repository's ``assets/phase_diagram.json``, :func:`app.phase.default_phase_diagram`).

Routes: ``/`` the dashboard; ``/granviz/status`` a JSON summary (slots in
use, each run's time and steps/s, the resident memory) for monitoring and tests.

Sessions: Bokeh discards a session a few seconds after its tab closed
(``unused_session_lifetime_ms``); Panel then calls the dashboard's
``on_session_destroyed`` hook, which stops and joins its threads and so
frees its simulation slot.

Memory: a closed tab's Python objects (its Bokeh document, history, threads)
are all freed, but glibc keeps the freed heap of the tab's threads in their
malloc arenas, so the server's resident memory grew with every tab opened
and closed. Shortly after a session is destroyed :func:`release_memory`
runs a garbage collection and ``malloc_trim(0)``, which hands the free pages
of every arena back to the kernel (glibc; elsewhere only the collection).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import json
import threading

import panel as pn

from .dashboard import Dashboard
from .session import SimSlots
from .widgets import local_fast_design

__all__ = ["make_app", "serve", "local_fast_design", "StatusHandler", "release_memory",
           "rss_mb"]

#: Bokeh server settings: check for closed tabs every second and discard a
#: session 5 s after its last connection closed (long enough for a slow
#: first page load to connect its websocket).
CHECK_UNUSED_MS = 1000
UNUSED_LIFETIME_MS = 5000

#: Largest websocket message, hence largest uploaded run file, bytes.
UPLOAD_LIMIT_BYTES = 256 * 1024 * 1024

#: Seconds between a session's destruction and the memory release: Bokeh
#: drops its document after the destroy hooks have run.
RELEASE_DELAY_S = 1.0

_release_lock = threading.Lock()
_release_timer = None


def _malloc_trim():
    name = ctypes.util.find_library("c")
    try:
        trim = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError, TypeError):  # not glibc
        return False
    trim.argtypes = [ctypes.c_size_t]
    trim(0)
    return True


def release_memory():
    """Collect garbage, then return free heap pages to the kernel.

    Returns
    -------
    bool
        True if ``malloc_trim`` ran (glibc).
    """
    gc.collect()
    return _malloc_trim()


def release_memory_soon(delay=RELEASE_DELAY_S):
    """:func:`release_memory` in ``delay`` s on a timer thread (calls coalesce)."""
    global _release_timer

    def run():
        global _release_timer
        with _release_lock:
            _release_timer = None
        release_memory()

    with _release_lock:
        if _release_timer is None:
            _release_timer = threading.Timer(delay, run)
            _release_timer.name = "granviz-release-memory"
            _release_timer.daemon = True
            _release_timer.start()


def rss_mb(pid="self"):
    """Resident memory of a process (``/proc/PID/status``, Linux), MB; None elsewhere."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None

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
            st["rss_mb"] = rss_mb()
            self.write(json.dumps(st, default=float))

    return StatusHandler


StatusHandler = None  # set on first use (tornado imported lazily)


def make_app(slots, base_params=None, period_ms=200, max_fps=6.0, run_dir=None, history=None,
             phase_diagram=None):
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
    phase_diagram : str, optional
        Sweep summary of the phase-diagram panel (None: none).
    """
    def app():
        args = dict(pn.state.session_args or {})
        dash = Dashboard(slots=slots, args=args, base_params=base_params,
                         period_ms=period_ms, max_fps=max_fps, run_dir=run_dir,
                         history=history, phase_diagram=phase_diagram)
        view = dash.servable()
        pn.state.on_session_destroyed(lambda _ctx: release_memory_soon())
        return view

    return app


def serve(port=5006, address="127.0.0.1", max_sims=None, *, show=False, threaded=False,
          websocket_origin=None, base_params=None, period_ms=200, max_fps=6.0,
          run_dir=None, history=None, phase_diagram=None, verbose=True):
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
    phase_diagram : str or os.PathLike, optional
        Sweep summary JSON of the phase-diagram panel (default: the
        repository's ``assets/phase_diagram.json`` if it has one); read by
        each new tab, so a newer file shows in the next tab.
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
    from .phase import default_phase_diagram

    phase_diagram = (default_phase_diagram() if phase_diagram is None
                     else os.path.abspath(os.fspath(phase_diagram)))
    pn.extension(design=local_fast_design())
    pn.config.design = local_fast_design()
    server = pn.serve(
        make_app(slots, base_params, period_ms, max_fps, run_dir, history, phase_diagram),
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
