import math

import pytest

from sim import SimParams, Simulation


def test_defaults_are_the_paper_cell():
    p = SimParams()
    assert p.box == (6.0, 2.0, 80.0)
    assert p.hydro == "sd" and p.n == 30 and p.st == 10.0


@pytest.mark.parametrize("field, value, words", [
    ("st", -1.0, "st"),
    ("st", float("nan"), "st"),
    ("n", 0, "n"),
    ("n", 2.5, "n"),
    ("box", (6.0, 1.5, 80.0), "box[1]"),
    ("box", (6.0, 2.0), "box"),
    ("box", (6.0, float("inf"), 80.0), "box[1]"),
    ("hydro", "stokes", "hydro"),
    ("dt", 0.0, "dt"),
    ("dt", -0.1, "dt"),
    ("dt", float("inf"), "dt"),
    ("dt", "fast", "dt"),
    ("seed", -3, "seed"),
    ("r_lub", 1.0, "r_lub"),
    ("tol", 0.0, "tol"),
    ("hydro_every", 0, "hydro_every"),
    ("gap_min", float("nan"), "gap_min"),
    ("restitution", "sticky", "restitution"),
    ("restitution", 0.5, "restitution"),
    ("rest_speed", -0.01, "rest_speed"),
    ("rest_speed", float("inf"), "rest_speed"),
    ("rest_speed", "slow", "rest_speed"),
])
def test_bad_input_names_the_field(field, value, words):
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
        SimParams(**{field: value})


def test_st_inf_is_allowed_and_presets_match_table_one():
    # Ichiki (1995) Table I
    assert SimParams(st=math.inf).st == math.inf
    expected = {"a": (0.0, 30), "b": (10.0, 30), "c": (100.0, 30), "d": (10.0, 15),
                "e": (math.inf, 30)}
    for name, (st, n) in expected.items():
        p = SimParams.preset(name)
        assert (p.st, p.n, p.box) == (st, n, (6.0, 2.0, 80.0))
    with pytest.raises(ValueError, match="preset"):
        SimParams.preset("z")


def test_dict_round_trip():
    p = SimParams(st=math.inf, n=7, wall=True, seed=3)
    assert SimParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="unknown"):
        SimParams.from_dict({**p.to_dict(), "colour": 1})


def test_parameters_stored_before_the_contact_fields_take_their_defaults():
    p = SimParams(restitution="wet", rest_speed=0.05)
    assert SimParams.from_dict(p.to_dict()) == p
    old = {k: v for k, v in p.to_dict().items() if k not in ("restitution", "rest_speed")}
    q = SimParams.from_dict(old)
    # such runs ran without resting, whatever the default is now
    assert q.restitution == "elastic" and q.rest_speed == 0.0
    assert SimParams().rest_speed == 0.01


def test_bad_st_change_between_steps_is_refused():
    s = Simulation(SimParams(hydro="none", n=3))
    with pytest.raises(ValueError, match="st"):
        s.st = -2
    assert s.st == 10.0
