"""The render thread: PNG frames of live snapshots and of replay requests."""

from io import BytesIO

import numpy as np
import pytest
from PIL import Image

from app.buffer import Snapshot, SnapshotBuffer
from app.rendering import RenderWorker, encode_png

from .waiting import wait_for

BOX = np.array([6.0, 2.0, 80.0])


def _image(png):
    return np.asarray(Image.open(BytesIO(png)).convert("RGB"))


def test_encode_png_round_trips_the_pixels():
    img = np.random.default_rng(0).integers(0, 256, (30, 20, 3), dtype=np.uint8)
    assert np.array_equal(_image(encode_png(img)), img)


def test_live_snapshots_and_replay_frames_are_drawn_and_the_thread_ends():
    buf = SnapshotBuffer()
    pos = np.array([[3.0, 0.0, 10.0 + 8.0 * k] for k in range(8)])
    vel = np.zeros_like(pos)
    vel[:, 2] = -np.linspace(0.1, 1.0, 8)
    buf.publish(Snapshot(generation=1, positions=pos, velocities=vel, box=BOX, time=4.5))
    w = RenderWorker(buf, window_size=(48, 160), max_fps=20).start()
    try:
        live = wait_for(w.latest, what="a live frame")
        assert live.key[0] == "live" and live.time == 4.5
        img = _image(live.png)
        assert img.shape == (160, 48, 3)
        assert (img.max(-1) - img.min(-1) > 40).sum() > 50  # coloured spheres
        rid = w.show_frame(pos[:4], vel[:4], np.zeros((0, 3)), BOX, 9.0)
        rep = wait_for(lambda: (lambda f: f if f.key == ("replay", rid) else None)(
            w.latest()), what="the replay frame")
        assert rep.time == 9.0 and rep.png != live.png
        with pytest.raises(ValueError, match="color_by must be"):
            w.set_color_by("size")
        assert w.error is None
    finally:
        assert w.stop(timeout=10)
    assert not w.is_alive()
