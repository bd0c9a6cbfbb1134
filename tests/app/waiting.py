"""Waiting for the dashboard's threads in tests."""

import time


def wait_for(cond, timeout=30.0, what="condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def running_snapshot(s, t_min=0.0):
    return wait_for(lambda: (lambda x: x if x is not None and x.status == "running"
                             and x.time >= t_min else None)(s.buffer.latest()),
                    what=f"a running snapshot with t >= {t_min}")
