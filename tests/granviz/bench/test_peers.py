"""granviz/bench/peers.py: chart 4, the periodic mobility product against its peers.

pystokes is optional. Whether it is installed decides what the chart must
say, and both cases are asserted: absent, the JSON names the import error
and its rows hold no timing; present, it ran at the stated accuracy with a
positive time.
"""

import importlib.util

import numpy as np

from granviz.bench import peers

HAVE_PYSTOKES = importlib.util.find_spec("pystokes") is not None


def test_random_cube_places_non_overlapping_spheres_inside():
    side = 10.0
    pos = peers._random_cube(30, side, seed=1)
    assert pos.shape == (30, 3) and np.all((pos >= 0) & (pos < side))
    d = pos[:, None] - pos[None]
    d -= side * np.round(d / side)
    r = np.sqrt((d ** 2).sum(-1)) + 10.0 * np.eye(30)
    assert r.min() >= 2.0
    assert np.array_equal(pos, peers._random_cube(30, side, seed=1))


def test_ours_and_the_numpy_twin_reach_the_stated_accuracy(load):
    res = load("peers")
    assert [(c["n"], c["tol"]) for c in res["cases"]] == [(30, 1e-6)]
    for case in res["cases"]:
        for name in ("ours", "numpy"):
            assert case[name]["max_abs_err"] <= case["tol"]
            assert case[name]["seconds"] > 0
        assert case["numpy"]["ratio"] > 0


def test_pystokes_entry_matches_whether_it_is_installed(load):
    res = load("peers")
    info = res["pystokes"]
    if HAVE_PYSTOKES:
        assert info["error"] is None and isinstance(info["version"], str)
    else:
        assert info["version"] is None
        assert info["error"].startswith(("ModuleNotFoundError", "ImportError"))
        assert "pystokes" in info["error"]
    for case in res["cases"]:
        ps = case["pystokes"]
        if HAVE_PYSTOKES:
            # it reached the tolerance (the chart's pystokes settings come
            # from a scan of its image boxes and Fourier modes) and was timed
            assert "skipped" not in ps, ps.get("skipped")
            assert ps["max_abs_err"] <= case["tol"]
            assert ps["seconds"] > 0 and ps["ratio"] > 0
            assert ps["Nb"] >= 1 and ps["Nm"] >= 2
        else:
            assert ps == {"skipped": info["error"]}


def test_a_failing_pystokes_is_reported_not_timed(monkeypatch):
    # whatever is installed: a pystokes that fails to load is a finding in the JSON
    monkeypatch.setattr(peers, "pystokes_status", lambda: (None, None, "ImportError: broken"))
    res = peers.chart_peers(quick=True, repeats=2)
    assert res["pystokes"] == {"version": None, "error": "ImportError: broken"}
    for case in res["cases"]:
        assert case["pystokes"] == {"skipped": "ImportError: broken"}
        assert set(case["ours"]) == {"max_abs_err", "seconds"}
        assert set(case["numpy"]) == {"max_abs_err", "seconds", "ratio"}
