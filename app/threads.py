"""Scheduling priority of the dashboard's presentation threads.

The render thread (PyVista) and the analysis thread (running spectrum)
draw pictures of the simulation; the simulation thread makes it. On a
machine whose cores are shared with the browser, the three contend with
the browser's own threads whenever the page updates. Raising the nice
value of the presentation threads makes the kernel's scheduler give the
simulation thread (and the browser) the CPU first; the pictures still get
every idle cycle, which is most of them (the effect is measured by
``python -m granviz.cli.dashboard_bench``; figures in the README).

Only on Linux, where a thread has its own nice value (``setpriority`` on
the thread id); elsewhere nothing changes.
"""

from __future__ import annotations

import os
import sys
import threading

__all__ = ["PRESENTATION_NICE", "RENDER_NICE", "lower_this_thread", "thread_nice"]

#: Nice increment of the analysis and recorder threads.
PRESENTATION_NICE = 10
#: Nice increment of the render thread: smaller, because its frames are
#: what the page shows moving. On 2 cores shared with other processes (load
#: 4-7; ``dashboard_bench --hydro auto``, 2 rounds, two interleaved runs
#: each) the particle image changed per second at +5 / +10: 5.0, 5.0 / 4.0,
#: 4.5 with preset b320; 4.0, 4.0 / 3.6, 3.5 with b1280; 4.7, 4.8 / 4.3, 4.2
#: in the paper's cell, whose simulation ran as fast (0.56, 0.62 / 0.61,
#: 0.60 of the stand-alone loop).
RENDER_NICE = 5


def lower_this_thread(increment=PRESENTATION_NICE):
    """Raise the calling thread's nice value by ``increment`` (Linux only).

    Returns
    -------
    bool
        True if the priority was changed.
    """
    if not sys.platform.startswith("linux") or increment <= 0:
        return False
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid)
                                                 + int(increment)))
    except OSError:
        return False
    return True


def thread_nice(native_id):
    """Nice value of a thread of this process, by its native id (Linux)."""
    return os.getpriority(os.PRIO_PROCESS, int(native_id))
