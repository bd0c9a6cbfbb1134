"""Run-file storage: the budget plan, its projected size against real files, compact
slab counts and a kymograph every few samples, and the analyses on such files
(granviz.runs.storage, granviz.runs.runfile)."""

import json
import math
import os

import h5py
import numpy as np
import pytest

from granviz.runs.runfile import RunFile, RunWriter, open_run
from granviz.runs.runner import run_to_file
from granviz.runs.sampling import SamplingGrid
from granviz.runs.storage import plan_storage, projected_file_bytes
from sim import SimParams, Simulation

from .layout_manifest import REFERENCE, RUNS, manifest


#: datasets whose values follow the floating-point trajectory: bitwise only on the
#: kind of CPU the reference was made on (on an AMD EPYC all four differ in all
#: three runs, at 513a6dc's code as now), so their values are checked against
#: the simulation itself instead
TRAJECTORY = ("observables/kymograph/value", "observables/v_bar/value",
              "particles/all/position/value", "particles/all/velocity/value")


def test_default_run_files_keep_their_datasets(tmp_path):
    """`granviz run` defaults write the datasets the code before the storage plan
    wrote: names, dtypes, shapes, chunks, shared step/time and values, bitwise
    (reference: tests/granviz/runs/data/default_layout.json, generated at 513a6dc;
    see layout_manifest.py). The frames' positions and velocities are those of the
    simulation at the frames' times, bitwise."""
    from granviz import cli

    with open(REFERENCE) as fh:
        ref = json.load(fh)
    for name, args in RUNS.items():
        out = tmp_path / f"{name}.h5"
        assert cli.main(["run", *args, "--out", str(out), "--no-progress"]) == 0
        got = manifest(out)
        assert got.keys() == ref[name].keys(), name
        for ds, entry in ref[name].items():
            if ds in TRAJECTORY:
                entry = {k: v for k, v in entry.items() if k != "sha256"}
                assert {k: v for k, v in got[ds].items() if k != "sha256"} == entry, (name, ds)
            else:
                assert got[ds] == entry, (name, ds)
        with RunFile(out) as rf:
            params = rf.params
        with h5py.File(out, "r") as f:
            steps = f["particles/all/position/step"][()]
            pos = f["particles/all/position/value"][()]
            vel = f["particles/all/velocity/value"][()]
        s = Simulation(params)
        for k, step in enumerate(steps):
            s.step(int(step) - s.step_count)
            assert np.array_equal(pos[k], s.positions), (name, k)
            assert np.array_equal(vel[k], s.velocities), (name, k)


def test_projected_size_is_the_real_size_of_a_run_file(tmp_path):
    # Lz = 160, N = 60 (the study's density) for 3000 a/U0 under a 2 MB budget:
    # both intervals coarsen; the file is written by the real run loop
    lz, n, t_end = 160.0, 60, 3000.0
    plan = plan_storage(lz, n, t_end, 0.3, 2.0e6)
    assert plan.fits and plan.kymograph_every > 1 and plan.position_every > 50
    params = SimParams(st=10.0, n=n, box=(6.0, 2.0, lz), hydro="none", dt=0.3, seed=2)
    out = tmp_path / "long.h5"
    run_to_file(params, t_end, out, grid=plan.grid, progress=False)
    real = os.path.getsize(out)
    # measured: the projection is 0.03 % above the real size here (and within
    # 0.1 % for N = 30 and 120, hydro none and sd); the brief asks for 10 %
    assert abs(real / plan.projected_bytes - 1.0) < 0.10
    assert real <= plan.budget_bytes
    with RunFile(out) as rf:
        sm = rf.sampling
        assert sm["kymograph_every"] == plan.kymograph_every
        assert sm["position_every"] == plan.position_every
        assert sm["projected_bytes"] == plan.projected_bytes
        assert sm["budget_bytes"] == 2.0e6 and sm["slab_dtype"] == "uint8"
        assert rf.n_samples == plan.n_samples == 10001
        assert rf.n_kymograph_rows == math.ceil(10001 / plan.kymograph_every)
        assert rf.n_frames == math.ceil(10001 / plan.position_every)
        np.testing.assert_array_equal(rf.kymograph_times,
                                      rf.sample_times[::plan.kymograph_every])
        assert rf.h5["observables/slab_density/value"].dtype == np.uint8


def test_plan_keeps_every_row_when_it_fits():
    # the paper's cell for 8000 a/U0 under 1 GB: a kymograph row every sample,
    # frames at the finest interval (15 a/U0)
    p = plan_storage(80.0, 30, 8000.0)
    assert p.fits and p.kymograph_every == 1 and p.position_every == 50
    assert p.grid.kymograph_every is None and p.grid.position_every == 15.0
    assert p.grid.n_slabs == 20 and p.grid.n_bins == 80 and p.slab_dtype == "uint8"
    assert p.projected_bytes == projected_file_bytes(30, 20, 80, p.n_samples, 1, 50,
                                                     np.uint8)["total"]


def test_plan_coarsens_the_kymograph_and_frames_of_long_pipes():
    # Lz = 1280 at the study's density and record (St' = 10): the kymograph at
    # every sample alone would take 9.3 GB
    lz, n, t_end = 1280.0, 480, 271_778.0
    p = plan_storage(lz, n, t_end)
    assert p.fits and p.projected_bytes <= 1e9
    assert p.slab_dtype == "uint16"  # N = 480 > 255
    assert p.kymograph_every > 1 and p.position_every > 50
    # the slab series stays at every sample: n_samples rows of 320 uint16
    assert p.samples_bytes >= p.n_samples * (320 * 2 + 32)
    # half the budget: coarser (never finer) intervals, and within it
    q = plan_storage(lz, n, t_end, budget_bytes=0.8e9)
    assert q.fits and q.projected_bytes <= 0.8e9
    assert q.kymograph_every >= p.kymograph_every and q.position_every >= p.position_every
    assert (q.kymograph_every, q.position_every) != (p.kymograph_every, p.position_every)
    # the rule: what the slab series leaves is split in halves; the kymograph takes
    # the finest interval within its half, the frames the finest within the rest
    one_row = projected_file_bytes(n, 320, 1280, p.n_samples, p.n_samples, p.n_samples,
                                   np.uint16)["total"]
    rest = 1e9 - one_row

    def kymo(k):
        return projected_file_bytes(n, 320, 1280, p.n_samples, k, p.n_samples,
                                    np.uint16)["total"] - one_row

    assert kymo(p.kymograph_every) <= rest / 2 < kymo(p.kymograph_every - 1)
    # Lz = 2560 for 817 648 a/U0: the slab counts alone are 3.6 GB
    r = plan_storage(2560.0, 960, 817_648.0)
    assert not r.fits and r.samples_bytes > 1e9


def test_plan_bad_input():
    with pytest.raises(ValueError, match="budget_bytes"):
        plan_storage(80.0, 30, 100.0, budget_bytes=0)
    with pytest.raises(ValueError, match="n must be"):
        plan_storage(80.0, 0, 100.0)
    with pytest.raises(ValueError, match="t_end"):
        plan_storage(80.0, 30, -1.0)
    with pytest.raises(ValueError, match="differs from dt_sample"):
        plan_storage(80.0, 30, 100.0, 0.3, grid=SamplingGrid(dt_sample=0.6))


def test_grid_fields_of_the_storage_are_checked():
    with pytest.raises(ValueError, match="compact_slabs needs slab_rule 'count'"):
        SamplingGrid(compact_slabs=True, slab_rule="volume")
    with pytest.raises(ValueError, match="kymograph_every"):
        SamplingGrid(kymograph_every=-1.0)
    with pytest.raises(ValueError, match="kymograph_every = 0.45 must be a whole multiple"):
        SamplingGrid(kymograph_every=0.45).plan(0.1)


def test_compact_strided_file_holds_the_rows_of_the_full_file(tmp_path):
    """Same run, two grids: slabs stored as uint8 read back bitwise as the float64
    ones; the strided kymograph and frames are the full file's rows 0, k, 2k, ..."""
    params = SimParams.preset("b", hydro="rpy", dt=0.3, seed=3)
    full, comp = tmp_path / "full.h5", tmp_path / "compact.h5"
    run_to_file(params, 60.0, full, grid=SamplingGrid(position_every=0.3), progress=False)
    run_to_file(params, 60.0, comp, progress=False,
                grid=SamplingGrid(position_every=1.5, kymograph_every=1.2, compact_slabs=True))
    with open_run(full) as a, open_run(comp) as b:
        assert b.h5["observables/slab_density/value"].dtype == np.uint8
        assert b.slab_density.dtype == np.float64
        for name in ("slab_density", "v_bar", "n_collisions", "sample_times", "sample_steps"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert b.kymograph_every == 4 and b.kymograph_dt == pytest.approx(1.2)
        np.testing.assert_array_equal(b.kymograph, a.kymograph[::4])
        np.testing.assert_array_equal(b.kymograph_times, a.sample_times[::4])
        np.testing.assert_array_equal(b.kymograph_steps, a.sample_steps[::4])
        np.testing.assert_array_equal(b.positions, a.positions[::5])
        np.testing.assert_array_equal(b.velocities, a.velocities[::5])
        assert b.kymograph_slice(5, 13) == slice(2, 4)  # rows of samples 8 and 12
        assert b.kymograph_slice(-8, None) == slice(49, 51)  # samples 196, 200 of 201
        # the kymograph has its own step/time; the other observables share theirs
        obs = b.h5["observables"]
        assert obs["kymograph/time"].id != obs["slab_density/time"].id
        assert obs["v_bar/time"].id == obs["slab_density/time"].id


def test_writer_needs_a_kymograph_row_on_its_grid_and_whole_counts(tmp_path):
    params = SimParams(st=10.0, n=4, box=(6.0, 2.0, 16.0), hydro="none", dt=0.3)
    grid = SamplingGrid(n_slabs=4, n_bins=16, kymograph_every=0.6, compact_slabs=True)
    with RunWriter.create(tmp_path / "w.h5", params, grid=grid) as w:
        w.add_sample(0, 0.0, np.array([1, 1, 2, 0]), np.zeros(16), 0.0, 0)
        w.add_sample(1, 0.3, np.array([1, 1, 2, 0]), None, 0.0, 0)  # off the grid: none
        with pytest.raises(ValueError, match="sample 2 needs a kymograph row"):
            w.add_sample(2, 0.6, np.array([1, 1, 2, 0]), None, 0.0, 0)
        with pytest.raises(ValueError, match="sample 2: slab densities are not whole counts"):
            w.add_sample(2, 0.6, np.array([0.5, 1, 2, 0.5]), np.zeros(16), 0.0, 0)
        with pytest.raises(ValueError, match="not whole counts"):
            w.add_sample(2, 0.6, np.array([256, 1, 2, 0]), np.zeros(16), 0.0, 0)
        w.add_sample(2, 0.6, np.array([0, 1, 2, 1]), np.zeros(16), 0.0, 0)
        w.flush()
    with open_run(tmp_path / "w.h5") as rf:
        assert rf.n_samples == 3 and rf.n_kymograph_rows == 2
        np.testing.assert_array_equal(rf.slab_density[2], [0, 1, 2, 1])
        np.testing.assert_array_equal(rf.kymograph_times, [0.0, 0.6])


def test_old_files_without_the_storage_attributes_still_load(tmp_path):
    params = SimParams(st=10.0, n=4, box=(6.0, 2.0, 16.0), hydro="none", dt=0.3)
    path = tmp_path / "old.h5"
    run_to_file(params, 3.0, path, progress=False, n_slabs=4, n_bins=16)
    with h5py.File(path, "r+") as f:  # as a file written before these attributes
        for key in ("kymograph_every", "slab_dtype", "projected_bytes"):
            del f["parameters/sampling"].attrs[key]
    with open_run(path) as rf:
        assert rf.kymograph_every == 1 and rf.n_kymograph_rows == rf.n_samples == 11
        g = SamplingGrid.from_run_file(rf.sampling)
        assert g.kymograph_every is None and not g.compact_slabs and g.budget_bytes is None
    res = run_to_file(None, 6.0, path, resume=True, progress=False)
    assert res.complete and res.n_samples == 21


def test_analyses_read_a_strided_file(tmp_path):
    """Table II's analysis, the cluster measures, ``granviz analyze`` and the study's
    run analysis on a file with a kymograph row every 4 samples and frames every
    6 a/U0, against the same run stored in full: the slab spectra and alpha are
    bitwise the same; V_c from the strided kymograph within 2 % (measured 0.3 %
    here; on the pipe-length study's files at Lz = 80 ... 640, V_c moved by at
    most 1 % for kymograph rows up to 14.4 a/U0 apart)."""
    from granviz.cli.analyze import analyze_file
    from granviz.paper.table2 import analyze_run
    from granviz.runs.measures import measure_run
    from granviz.studies.pipe_length import analyze_pipe_run

    params = SimParams.preset("b", dt=0.3, r_lub=5.0, hydro_every=4, seed=1)
    full, strided = tmp_path / "full.h5", tmp_path / "strided.h5"
    run_to_file(params, 1300.0, full, grid=SamplingGrid(position_every=1.5), progress=False)
    run_to_file(params, 1300.0, strided, progress=False,
                grid=SamplingGrid(position_every=6.0, kymograph_every=1.2, compact_slabs=True))
    a, b = analyze_run(full), analyze_run(strided)
    assert a["n_last"] == b["n_last"] == 4096
    np.testing.assert_array_equal(a["slab"], b["slab"])
    assert a["alpha"] == b["alpha"] and math.isfinite(a["alpha"])
    assert b["kymo"].shape == (1024, 80) and b["kymo_dt"] == pytest.approx(1.2)
    assert b["slab_volume"] is None and a["slab_volume"] is not None
    assert b["V_c"] == pytest.approx(a["V_c"], rel=0.02) and a["V_c"] > 0.05
    ma, mb = measure_run(full), measure_run(strided)
    assert mb["V_c"] == pytest.approx(ma["V_c"], rel=0.02)
    assert mb["collision_rate"] == ma["collision_rate"]
    assert mb["dt_frame"] == pytest.approx(6.0) and mb["n_frames"] >= 100
    # (this run's pattern outlasts its short record on main: persistence inf in both files)
    assert math.isfinite(mb["cluster_lifetime"])
    assert mb["pattern_persistence"] == ma["pattern_persistence"] or (
        mb["pattern_persistence"] == pytest.approx(ma["pattern_persistence"], rel=0.05))
    fa, fb = analyze_file(str(full), None), analyze_file(str(strided), None)
    assert fb["alpha"] == fa["alpha"] and fb["V_c"] == pytest.approx(fa["V_c"], rel=0.02)
    pa, pb = analyze_pipe_run(full, t_skip=300.0), analyze_pipe_run(strided, t_skip=300.0)
    assert pb["kymo_stride"] == 4 and pb["kymograph_every"] == 4
    assert pb["V_c"] == pytest.approx(pa["V_c"], rel=0.02)
    assert pb["log10_knee"] == pa["log10_knee"] and pb["alpha"] == pa["alpha"]
