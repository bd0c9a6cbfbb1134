"""The kymograph and spectrum figures, updated in place."""

import numpy as np
from bokeh.models import NoOverlap

from app.analysis import live_analysis
from app.plots import KymographPlot, SpectrumPlot

from .test_analysis import _travelling_wave


def test_kymograph_update_replaces_the_image_and_the_time_range():
    p = KymographPlot(80.0, n_bins=80, css_classes=["gv-kymo"])
    t = 10000.0 + 0.3 * np.arange(50)
    k = np.random.default_rng(1).random((50, 80))
    p.update(t, k, 80.0, vmax=2.0)
    src = p.figure.renderers[0].data_source.data
    img = src["image"][0]
    assert img.shape == (80, 50)  # z rows, time columns
    assert np.allclose(img, k.T)
    assert p.figure.x_range.start == t[0] - 0.15 and p.figure.x_range.end == t[-1] + 0.15
    assert p.figure.renderers[0].glyph.color_mapper.high == 2.0
    assert p.figure.css_classes == ["gv-kymo"] and p.n_updates == 1


def test_kymograph_time_labels_cannot_collide():
    # five-digit times past t = 10**4 ran together in the frame: few ticks,
    # and Bokeh drops a label that would overlap its neighbour (the browser
    # test measures the drawn labels)
    axis = KymographPlot().figure.xaxis[0]
    assert axis.ticker.desired_num_ticks == 4
    assert isinstance(axis.major_label_policy, NoOverlap)


def test_spectrum_shows_a_note_then_the_spectrum_with_fit_and_marks():
    p = SpectrumPlot()
    assert p.figure.title.text == "spectrum of slab densities"
    head = p.figure.renderers[4].data_source.data
    assert "waiting for samples" in list(head.values())[-1][0]
    res = live_analysis(*_travelling_wave(5000), 80.0, 0.3)
    p.update(res)
    assert p.figure.title.text == "spectrum, 4096 samples"
    spec = p.figure.renderers[0].data_source.data
    x = next(v for k, v in spec.items() if "f" in k.lower())
    assert len(x) == int(np.sum(np.asarray(res["S"]) > 0))
    labels = p.figure.renderers[3].data_source.data
    assert set(next(v for v in labels.values() if isinstance(v, list))) == {"f_c", "f_s"}
    assert p.n_updates == 1
    p.update(None)
    assert p.figure.title.text == "spectrum of slab densities"
