"""``granviz bench plug``: saved states round trip, timing rows, bad input (no timing asserted)."""

import json
from pathlib import Path

import numpy as np
import pytest

from granviz.bench.plug import DEFAULT_STATES, load_states, make_states, time_states

REPO = Path(__file__).resolve().parents[3]
from granviz.cli import main


def test_saved_states_continue_the_run_bitwise(tmp_path):
    from sim import SimParams, Simulation

    p = SimParams(st=10.0, n=12, hydro="none", seed=3)
    path = str(tmp_path / "s.npz")
    saved = make_states(path, p, times=(3.0, 6.0), log=lambda *a: None)
    assert saved == pytest.approx([3.0, 6.0], abs=p.dt)
    p2, states = load_states(path)
    assert p2 == p and [t for t, _ in states] == saved
    # a state continues exactly as the run that wrote it
    ref = Simulation(p)
    ref.run(saved[1])
    ref.step(20)
    s = Simulation.from_state(p2, states[1][1])
    s.step(20)
    assert np.array_equal(s.positions, ref.positions) and s.n_collisions == ref.n_collisions


def test_the_shipped_states_are_the_plug_of_the_n120_pipe():
    p, states = load_states(str(REPO / DEFAULT_STATES))
    assert (p.n, p.st, tuple(p.box), p.dt, p.seed) == (120, 10.0, (6.0, 2.0, 320.0), 0.3, 0)
    assert [round(t) for t, _ in states] == [1800, 2100, 2400]
    # a plug: ~100-160 resting pairs (bench collisions, seed 0)
    assert all(len(st["rest"]) > 80 for _, st in states)


def test_rows_report_rests_and_collisions_a_step(tmp_path):
    from sim import SimParams

    p = SimParams(st=10.0, n=40, box=(6.0, 2.0, 40.0), hydro="none", seed=1)
    path = str(tmp_path / "s.npz")
    make_states(path, p, times=(60.0,), log=lambda *a: None)
    rows = time_states(path, steps=4, repeats=2, log=lambda *a: None)
    # by default each state with every rest projected at once and with SimParams' deferral
    assert [r["rest_overlap"] for r in rows] == [0.0, SimParams().rest_overlap]
    assert all(len(r["cpu_ms_all"]) == 2 for r in rows)
    r = rows[0]
    assert r["cpu_ms"] > 0.0 and r["contacts_ms"] > 0.0 and r["collisions"] >= r["rests"] >= 0.0
    assert r["max_overlap"] <= 1e-9 and rows[1]["max_overlap"] <= rows[1]["rest_overlap"]
    # the same work in every repeat: the counts come from the last, equal to any
    again = time_states(path, steps=4, repeats=1, log=lambda *a: None, rest_overlaps=(0.0,))
    assert len(again) == 1
    assert (again[0]["rests"], again[0]["collisions"]) == (r["rests"], r["collisions"])


@pytest.mark.parametrize("argv, msg", [
    (["--steps", "0"], "--steps and --repeats must be >= 1"),
    (["--states", "nowhere.npz"], "no saved plug states at nowhere.npz"),
    (["--states", str(REPO / DEFAULT_STATES), "--rest-overlap", "-1"],
     "SimParams.rest_overlap must lie in [0, 0.01)"),
])
def test_bad_input_is_one_line_before_anything_runs(tmp_path, capsys, monkeypatch, argv, msg):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "plug", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and "\n" not in err


def test_a_file_that_is_not_saved_states_is_one_line(tmp_path, capsys):
    bad = tmp_path / "x.npz"
    np.savez(bad, a=np.zeros(3))
    assert main(["bench", "plug", "--states", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is not a file of saved plug states" in err and "\n" not in err


def test_cli_prints_a_row_per_state_as_json(tmp_path, capsys):
    from sim import SimParams

    path = str(tmp_path / "s.npz")
    make_states(path, SimParams(st=10.0, n=12, hydro="none", seed=2), times=(3.0, 6.0),
                log=lambda *a: None)
    assert main(["bench", "plug", "--states", path, "--steps", "3", "--repeats", "1",
                 "--rest-overlap", "1e-4", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [round(r["t"]) for r in rows] == [3, 6] and all(r["steps"] == 3 for r in rows)
    assert all(r["rest_overlap"] == 1e-4 for r in rows)
