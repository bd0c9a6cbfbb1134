"""granviz/bench/measure.py: JSON writing, the one-thread limit, progress messages."""

import json
import math

import numpy as np
import pytest

from granviz.bench import measure


def test_write_json_turns_numpy_into_python_and_non_finite_into_null(tmp_path):
    data = {"a": np.float64(0.5), "b": np.int64(3), "c": np.bool_(True),
            "d": np.array([1.0, np.nan, np.inf, -np.inf]), "e": (np.float32(2.0), "x"),
            7: [{"f": float("nan")}], "g": None}
    path = tmp_path / "x.json"
    assert measure.write_json(str(path), data) == str(path)
    text = path.read_text(encoding="utf-8")
    assert text.endswith("\n") and "NaN" not in text and "Infinity" not in text
    back = json.loads(text)
    assert back == {"a": 0.5, "b": 3, "c": True, "d": [1.0, None, None, None],
                    "e": [2.0, "x"], "7": [{"f": None}], "g": None}
    assert type(back["b"]) is int and type(back["c"]) is bool


def test_write_json_keeps_finite_values_exactly(tmp_path):
    x = np.random.default_rng(0).normal(size=20) * 10.0 ** np.arange(-10, 10)
    path = tmp_path / "x.json"
    measure.write_json(str(path), {"x": x})
    assert json.loads(path.read_text())["x"] == x.tolist()


def test_one_thread_limits_the_blas_pool_inside_the_block():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    with measure.one_thread() as note:
        assert "limited to 1 thread" in note
        pools = threadpoolctl.threadpool_info()
        assert pools, "numpy's BLAS should be visible to threadpoolctl"
        assert all(p["num_threads"] == 1 for p in pools)


def test_log_to_routes_messages_inside_the_block_only():
    seen = []
    measure.log("nobody listens")
    with measure.log_to(seen.append):
        measure.log("one")
        with measure.log_to(None):
            measure.log("muted")
        measure.log("two")
    measure.log("after")
    assert seen == ["one", "two"]


def test_interleaved_seconds_times_every_function_every_repeat():
    calls = {"a": 0, "b": 0}

    def make(k):
        def fn():
            calls[k] += 1
        return fn

    out = measure.interleaved_seconds({"a": make("a"), "b": make("b")}, repeats=3, min_time=1e-4)
    assert set(out) == {"a", "b"}
    for k, ts in out.items():
        assert len(ts) == 3 and all(math.isfinite(t) and t >= 0 for t in ts)
        assert calls[k] >= 2 + 3  # two warm calls, then at least one per repeat
