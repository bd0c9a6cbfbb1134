"""The render thread of one dashboard session.

A :class:`granviz.render.particles.ParticleRenderer` owns one PyVista plotter and its
OpenGL context, which belong to the thread that created them. Each session
therefore gets one :class:`RenderWorker` thread that creates the renderer,
renders every frame and closes it; no other thread touches it.

What it draws: in live mode, the newest snapshot of the session's
:class:`app.buffer.SnapshotBuffer` (polled at ``max_fps``; a frame is only
drawn when the snapshot changed); in replay mode, the frame last handed to
:meth:`RenderWorker.show_frame`. The result is PNG bytes in a slot that the
session's periodic callback picks up (:meth:`RenderWorker.latest`).

A long pipe is drawn in columns side by side
(:func:`granviz.render.particles.best_layout`), in a picture as wide as they
need up to ``max_width`` (:func:`granviz.render.particles.picture_size`);
each frame says its size.
"""

from __future__ import annotations

import io
import threading
import time as _time

import numpy as np

from .threads import RENDER_NICE, lower_this_thread

__all__ = ["RenderWorker", "RenderedFrame", "encode_png"]


def encode_png(img):
    """PNG bytes of an (H, W, 3) uint8 image (fast zlib level: speed over size)."""
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


class RenderedFrame:
    """One rendered image.

    Attributes
    ----------
    key : tuple
        ``("live", generation, snapshot_version)`` or ``("replay", request_id)``.
    time : float
        Simulated time of the frame, a/U0.
    png : bytes
    seconds : float
        Wall time spent rendering and encoding, s.
    size : (int, int)
        Image width and height, px.
    """

    __slots__ = ("key", "time", "png", "seconds", "size")

    def __init__(self, key, time, png, seconds, size=None):
        self.key, self.time, self.png, self.seconds = key, time, png, seconds
        self.size = size


class RenderWorker:
    """Thread that renders particle images for one session.

    Parameters
    ----------
    buffer : app.buffer.SnapshotBuffer
        Source of live snapshots.
    window_size : (int, int)
        Image width and height, px (of a pipe drawn in one column).
    color_by : {"speed", "density"}
    max_fps : float
        Most frames per second (default 6: above the dashboard's 5 Hz
        refresh, and a bounded share of the CPU).
    max_width : int, optional
        Widest image of a long pipe's columns, px (default the width of
        ``window_size``).
    """

    def __init__(self, buffer, window_size=(190, 600), color_by="speed", max_fps=6.0,
                 name="granviz-render", max_width=None):
        self.buffer = buffer
        self.window_size = tuple(int(v) for v in window_size)
        self.max_width = self.window_size[0] if max_width is None else int(max_width)
        self._color_by = color_by
        self._period = 1.0 / float(max_fps)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._replay = None        # (request_id, positions, velocities, wall, box, time)
        self._replay_id = 0
        self._mode = "live"
        self._latest = None
        self._dirty = True         # re-render even if the snapshot did not change
        self.n_rendered = 0
        self.error = None
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)

    # -- control (any thread) -----------------------------------------------------

    def start(self):
        self._thread.start()
        return self

    @property
    def thread(self):
        return self._thread

    def is_alive(self):
        return self._thread.is_alive()

    def set_color_by(self, color_by):
        if color_by not in ("speed", "density"):
            raise ValueError(f"color_by must be 'speed' or 'density', got {color_by!r}")
        with self._lock:
            self._color_by = color_by
            self._dirty = True

    def follow_live(self):
        """Draw the session's live snapshots (the default)."""
        with self._lock:
            self._mode = "live"
            self._dirty = True

    def show_frame(self, positions, velocities, wall_positions, box, time):
        """Replay mode: draw this frame (newest request wins). Returns its id."""
        with self._lock:
            self._replay_id += 1
            self._replay = (self._replay_id, np.array(positions, float),
                            None if velocities is None else np.array(velocities, float),
                            np.array(wall_positions, float).reshape(-1, 3),
                            np.array(box, float), float(time))
            self._mode = "replay"
            self._dirty = True
            rid = self._replay_id
        return rid

    def latest(self):
        """The newest :class:`RenderedFrame`, or None."""
        with self._lock:
            return self._latest

    def stop(self, timeout=10.0):
        """Stop the thread (it closes its renderer) and join it."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    # -- the thread ---------------------------------------------------------------

    def _main(self):
        renderer = None
        lower_this_thread(RENDER_NICE)  # the simulation thread first (app.threads)
        last_key = None
        try:
            while not self._stop.is_set():
                t0 = _time.perf_counter()
                with self._lock:
                    mode, replay, color_by, dirty = (self._mode, self._replay,
                                                     self._color_by, self._dirty)
                    self._dirty = False
                job = None
                if mode == "replay" and replay is not None:
                    rid, pos, vel, wall, box, t = replay
                    key = ("replay", rid)
                    if dirty or key != last_key:
                        job = (key, pos, vel, wall, box, t)
                else:
                    snap = self.buffer.latest()
                    if snap is not None and len(snap.positions):
                        key = ("live", snap.generation, snap.version)
                        if dirty or key != last_key:
                            job = (key, snap.positions, snap.velocities,
                                   snap.wall_positions, snap.box, snap.time)
                if job is not None:
                    key, pos, vel, wall, box, t = job
                    try:
                        if (renderer is None or renderer.color_by != color_by
                                or not np.array_equal(renderer.box, box)):
                            if renderer is not None:
                                renderer.close()
                                renderer = None
                            from granviz.render import particles

                            w, h = self.window_size
                            size = particles.picture_size(box, h, w, self.max_width)
                            renderer = particles.ParticleRenderer(box, window_size=size,
                                                                  color_by=color_by)
                        img = renderer.render(pos, vel, wall if len(wall) else None)
                        png = encode_png(img)
                    except Exception as exc:  # show the error, keep the session alive
                        self.error = f"rendering failed: {exc!r}"
                    else:
                        self.error = None
                        frame = RenderedFrame(key, t, png, _time.perf_counter() - t0,
                                              renderer.window_size)
                        with self._lock:
                            self._latest = frame
                        self.n_rendered += 1
                    last_key = key
                # polling at the frame period bounds the frame rate and the
                # delay of a replay request alike; stop() ends the wait
                wait = self._period - (_time.perf_counter() - t0)
                if wait > 0:
                    self._stop.wait(wait)
        finally:
            if renderer is not None:
                renderer.close()
