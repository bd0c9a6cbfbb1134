"""The dashboard's menus and URL arguments (no server, no Panel)."""

import math

import pytest

import sim
from app.choices import (CUSTOM, HYDRO_CHOICES, RESTITUTION_CHOICES, ST_GRID, default_window,
                         hydro_options, n_max, nearest_st, params_from_args, preset_box,
                         preset_labels, preset_of, resolve_hydro, settings_label,
                         view_from_args)
from sim import SimParams


def test_st_grid_reaches_zero_and_infinity_on_a_log_scale():
    assert ST_GRID[0] == 0.0 and math.isinf(ST_GRID[-1])
    inner = ST_GRID[1:-1]
    assert inner[0] == 0.1 and inner[-1] == 1000.0
    assert all(b > a for a, b in zip(inner, inner[1:]))
    assert nearest_st(11.0) == 10.0 and nearest_st(0.0) == 0.0
    assert math.isinf(nearest_st(math.inf))


def test_presets_are_generated_from_sim_presets(monkeypatch):
    labels = preset_labels()
    # the paper's cell first, then the long pipes by length
    assert list(labels.values()) == ["a", "b", "c", "d", "e", "b320", "b1280", CUSTOM]
    for label, k in labels.items():
        if k != CUSTOM:
            p = sim.PRESETS[k]
            assert preset_of(p["st"], p["n"], preset_box(k)) == label
    assert preset_of(3.0, 30) == CUSTOM
    # the same St' and N in another cell are no preset
    assert preset_of(10.0, 30, (6.0, 2.0, 320.0)) == CUSTOM
    assert preset_of(10.0, 120) == CUSTOM
    # a preset added to sim shows up in the menu with its own values
    monkeypatch.setitem(sim.PRESETS, "z", {"st": 2.0, "n": 7})
    assert preset_labels()["(z) St' = 2, N = 7"] == "z"


def test_long_pipe_presets_keep_the_papers_density_and_run_b():
    # Ichiki (1995): N = 30 in 6 x 2 x 80, i.e. N = 0.375 Lz; run (b) St' = 10
    for name, lz, n in (("b320", 320.0, 120), ("b1280", 1280.0, 480)):
        p = SimParams.preset(name)
        assert (p.st, p.n, p.box) == (10.0, n, (6.0, 2.0, lz))
        assert p.n == 0.375 * lz
        label = next(k for k, v in preset_labels().items() if v == name)
        assert label == f"(b) in Lz = {lz:g}, N = {n}"
        # the URL argument gives the same run, with the default hydro menu entry
        q = params_from_args({"preset": name})
        assert (q.st, q.n, q.box) == (p.st, p.n, p.box)
        assert q.hydro_method == "auto"
    # 'auto' takes the O(N) pipe path at N = 480 (sim.hydro.PIPE_AUTO_MIN_N: sd from 200)
    from sim.hydro import choose_method
    assert choose_method((6.0, 2.0, 1280.0), "sd", 480) == "pipe"
    assert choose_method((6.0, 2.0, 320.0), "sd", 120) != "pipe"


def test_slider_range_and_kymograph_window_follow_the_pipe():
    assert n_max((6.0, 2.0, 80.0)) == 60      # the slider's end before long pipes
    assert n_max((6.0, 2.0, 1280.0)) == 960   # twice the paper's density
    assert default_window(80.0) == 1000.0
    assert default_window(320.0) == default_window(1280.0) == 3000.0
    assert view_from_args({}, SimParams.preset("b1280")).window == 3000.0
    assert view_from_args({"window": "150"}, SimParams.preset("b1280")).window == 150.0


def test_restitution_url_argument_and_menu():
    assert RESTITUTION_CHOICES == ["elastic", "wet"]
    assert params_from_args({}).restitution == "elastic"
    assert params_from_args({"restitution": "wet"}).restitution == "wet"
    with pytest.raises(ValueError, match="restitution"):
        params_from_args({"restitution": "sticky"})


def test_url_arguments_set_the_first_run():
    p = params_from_args({"preset": "d", "hydro": "rpy", "seed": "4", "wall": "1"})
    assert (p.st, p.n, p.hydro, p.seed, p.wall) == (10.0, 15, "rpy", 4, True)
    assert params_from_args({"st": [b"inf"]}).st == math.inf  # bytes, repeated: the last
    with pytest.raises(ValueError, match="preset must be one of"):
        params_from_args({"preset": "q"})
    with pytest.raises(ValueError, match="n='x' is not a number"):
        params_from_args({"n": "x"})


def test_url_arguments_set_the_view():
    base = SimParams()
    v = view_from_args({"speed": "30", "paused": "yes", "color": "density", "window": "all",
                        "run": "r.h5", "replay_t": "12.5", "hydro": "sd"}, base)
    assert (v.speed, v.paused, v.color, v.window, v.run, v.replay_t, v.hydro_choice) == (
        30.0, True, "density", None, "r.h5", 12.5, "sd")
    v = view_from_args({"speed": "fast", "color": "red", "window": "?", "replay_t": "x"}, base)
    assert v.warnings == ["ignored speed='fast': not a number"]
    assert (v.speed, v.color, v.window, v.replay_t, v.run) == (None, "speed", 1000.0, None,
                                                               None)
    assert view_from_args({}, base).hydro_choice == "auto"


def test_hydro_menu_and_its_hooks(monkeypatch):
    assert hydro_options() == list(sim.HYDRO_LEVELS) + ["auto"]
    monkeypatch.setitem(HYDRO_CHOICES, "cheapest", lambda p: p.replace(hydro="none", dt=0.05))
    assert hydro_options()[-1] == "cheapest"
    p = resolve_hydro(SimParams(n=9), "cheapest")
    assert (p.hydro, p.dt, p.n) == ("none", 0.05, 9)
    assert resolve_hydro(SimParams(), "rpy").hydro == "rpy"


def test_settings_label_names_what_runs():
    assert settings_label(SimParams(hydro="sd", r_lub=8.0, hydro_every=2, dt=0.3)) == \
        "r_lub 8, every 2, dt 0.3"
    assert settings_label(SimParams(hydro="none", dt=0.1)) == "dt 0.1"
