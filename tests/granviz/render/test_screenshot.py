"""``granviz screenshot`` without a browser: the three-panel PNG."""

import numpy as np
import pytest
from PIL import Image

from granviz.cli import main
from granviz.runs.runner import run_to_file
from sim import SimParams


def load(path):
    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def colourful(img, spread=40):
    return (img.max(-1) - img.min(-1)) > spread


def check_three_panels(img):
    """Pixel statistics of granviz.render.figures.three_panel_figure (width ratios 2.3 : 1 : 2.3)."""
    h, w, _ = img.shape
    assert (w, h) == (1280, 800)
    assert img.std() > 20  # not blank
    body = slice(int(0.1 * h), int(0.9 * h))
    kymo = img[body, int(0.06 * w):int(0.38 * w)]
    part = img[body, int(0.45 * w):int(0.55 * w)]
    spec = img[body, int(0.64 * w):int(0.98 * w)]
    grey = ~colourful(kymo, 12)
    # kymograph: many grey pixels, dark ones (dense) and light ones
    assert np.mean(grey & (kymo.max(-1) < 160)) > 0.03
    assert np.mean(kymo.min(-1) > 235) > 0.05
    # particles: coloured spheres (viridis), no colour anywhere in the kymograph
    assert colourful(part).sum() > 500
    assert colourful(kymo).sum() < 50
    # spectrum: a line in matplotlib's first colour, #1f77b4
    blue = (np.abs(spec - np.array([31, 119, 180])).sum(-1) < 60)
    assert blue.sum() > 300


def test_headless_png_of_a_new_run_has_three_panels(tmp_path, capsys):
    out = tmp_path / "shot.png"
    assert main(["screenshot", "--preset", "b", "--hydro", "rpy", "--n", "30", "--t-end", "90",
                 "--out", str(out), "--no-progress"]) == 0
    assert "wrote" in capsys.readouterr().out
    check_three_panels(load(out))


def test_headless_png_of_a_run_file_and_bad_files(tmp_path, capsys):
    run = tmp_path / "run.h5"
    run_to_file(SimParams(st=10.0, n=20, hydro="rpy", seed=1), 90.0, run, progress=False)
    out = tmp_path / "from_file.png"
    assert main(["screenshot", "--run", str(run), "--t-end", "85", "--out", str(out)]) == 0
    check_three_panels(load(out))
    bad = tmp_path / "bad.h5"
    bad.write_text("no hdf5 here")
    assert main(["screenshot", "--run", str(bad), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "not an HDF5 file" in err and err.count("\n") == 1
    assert main(["screenshot", "--run", str(run), "--n", "3",
                 "--out", str(tmp_path / "x.png")]) == 2
    assert "--run" in capsys.readouterr().err


@pytest.mark.parametrize("argv, words", [
    (["serve", "--port", "0"], "--port"),
    (["serve", "--max-sims", "0"], "--max-sims"),
    (["serve", "--history", "100"], "--history"),
    (["serve", "--phase-diagram", "no-such-summary.json"], "--phase-diagram: cannot read"),
    (["screenshot", "--t-end", "-1", "--out", "x.png"], "--t-end"),
])
def test_bad_command_lines_are_one_line_errors(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1
