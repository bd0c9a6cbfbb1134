"""Campaigns of runs: ensure_run and run_all (granviz.runs.campaign)."""

import os

import numpy as np
import pytest

from granviz.paper.table1 import plan_runs
from granviz.runs.campaign import ensure_run, run_all
from granviz.runs.runfile import RunFile
from granviz.runs.runner import run_to_file
from sim import SimParams


def test_run_all_refuses_a_foreign_file_before_running(tmp_path):
    specs = plan_runs(tmp_path, runs="d,e", seeds=1, hydro="none")
    run_to_file(specs[1].params.replace(seed=9), 3.0, specs[1].path, progress=False)
    with pytest.raises(ValueError, match="other parameters"):
        run_all(specs, 3.0, workers=1, progress=False)
    assert not os.path.exists(specs[0].path)  # nothing ran


def _tiny(hydro="rpy", st=10.0, n=30, seed=0):
    return SimParams(st=st, n=n, hydro=hydro, seed=seed)


def test_ensure_run_resumes_and_extends_bitwise(tmp_path):
    params = _tiny("none", st=10.0, n=12, seed=4)
    ref = tmp_path / "ref.h5"
    run_to_file(params, 60.0, ref, progress=False, position_every=15.0)
    with RunFile(ref) as rf:
        ref_slab, ref_kymo = rf.slab_density, rf.kymograph

    # an interrupted run: killed by an exception after 100 samples (30 a/U0 flushed)
    path = tmp_path / "run.h5"
    part = str(path) + ".part"

    def stop(sim, i):
        if i == 130:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_to_file(params, 60.0, part, progress=False, position_every=15.0, flush_every=30.0,
                    callback=stop)
    assert not path.exists()
    res = ensure_run(params, 60.0, path)
    assert res["status"] == "resumed" and res["resumed_from"] == pytest.approx(30.0)
    assert path.exists() and not os.path.exists(part)
    with RunFile(path) as rf:
        assert rf.complete
        np.testing.assert_array_equal(rf.slab_density, ref_slab)
        np.testing.assert_array_equal(rf.kymograph, ref_kymo)

    # a finished file is skipped and left alone
    mtime = os.stat(path).st_mtime_ns
    assert ensure_run(params, 60.0, path)["status"] == "skipped"
    assert os.stat(path).st_mtime_ns == mtime
    # a longer t_end extends it, continuing the same trajectory
    assert ensure_run(params, 90.0, path)["status"] == "extended"
    ref2 = tmp_path / "ref2.h5"
    run_to_file(params, 90.0, ref2, progress=False, position_every=15.0)
    with RunFile(path) as a, RunFile(ref2) as b:
        assert a.complete and a.n_samples == b.n_samples == 301
        np.testing.assert_array_equal(a.slab_density, b.slab_density)
    # other parameters in the same file name: refused, file untouched
    with pytest.raises(ValueError, match="other parameters"):
        ensure_run(params.replace(seed=5), 90.0, path)
