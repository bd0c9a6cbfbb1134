"""Shared input checks and JSON conversion (granviz.checks)."""

import json
import math

import numpy as np
import pytest

from granviz.checks import finite_array, json_safe, positive_float, positive_int


def test_json_safe_gives_strict_json():
    x = {1: [np.float64(math.nan), math.inf, -math.inf], "a": np.arange(3), "b": (np.int64(2),)}
    out = json_safe(x)
    assert out == {"1": [None, "inf", "-inf"], "a": [0, 1, 2], "b": [2]}
    json.dumps(out, allow_nan=False)  # raises on NaN or inf
    assert json_safe([math.inf, np.float32(-np.inf)], keep_inf=False) == [None, None]
    assert type(json_safe(np.bool_(True))) is bool


def test_checks_name_the_argument():
    with pytest.raises(ValueError, match=r"z must have shape \(N,\) or \(T, N\)"):
        finite_array(np.zeros((2, 2, 2)), "z", (1, 2))
    with pytest.raises(ValueError, match="z contains 1 NaN"):
        finite_array([0.0, math.nan], "z", (1,))
    with pytest.raises(ValueError, match="z is empty"):
        finite_array([], "z", (1,))
    with pytest.raises(ValueError, match="lz must be a positive finite number"):
        positive_float(-1, "lz")
    with pytest.raises(ValueError, match="n must be an integer >= 4"):
        positive_int(3, "n", minimum=4)
    with pytest.raises(ValueError, match="n must be an integer"):
        positive_int(True, "n")
    assert positive_int(np.int32(5), "n") == 5 and positive_float("2.5", "x") == 2.5
