"""The dashboard's menus and URL arguments (no server, no Panel)."""

import math

import pytest

import sim
from app.choices import (CUSTOM, HYDRO_CHOICES, ST_GRID, hydro_options, nearest_st,
                         params_from_args, preset_labels, preset_of, resolve_hydro,
                         settings_label, view_from_args)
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
    assert list(labels.values()) == sorted(sim.PRESETS) + [CUSTOM]
    for label, k in labels.items():
        if k != CUSTOM:
            p = sim.PRESETS[k]
            assert preset_of(p["st"], p["n"]) == label
    assert preset_of(3.0, 30) == CUSTOM
    # a preset added to sim shows up in the menu with its own values
    monkeypatch.setitem(sim.PRESETS, "z", {"st": 2.0, "n": 7})
    assert preset_labels()["(z) St' = 2, N = 7"] == "z"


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
