"""Run files: H5MD layout, round trip, crash safety, bad files (synthetic data)."""

import math
import os
import signal
import subprocess
import sys
import textwrap
import warnings
from dataclasses import fields

import h5py
import numpy as np
import pytest

import granviz
from granviz.runs.runfile import (
    CHUNK_BYTES,
    SCHEMA,
    SCHEMA_VERSION,
    RunFile,
    RunFileError,
    RunWriter,
    mdanalysis_universe,
    open_run,
)
from granviz.runs.storage import projected_file_bytes
from sim import SimParams

N_SLABS, N_BINS = 20, 80


def _state(k, rng):
    """A checkpoint with every kind of value the writer supports."""
    return {"xz": rng.random((5, 2)), "v": rng.random((5, 2)), "step_count": 6 * k,
            "st": math.inf, "flag": bool(k % 2), "name": "sd-ünï", "nothing": None,
            "nested": {"ids": np.arange(k + 1, dtype=np.int32), "c": np.complex128(1 + 2j)}}


@pytest.fixture
def written(tmp_path):
    """A closed run file of 25 samples and 5 frames, with a wall, and what went in."""
    rng = np.random.default_rng(42)
    params = SimParams(st=math.inf, n=5, box=(6.0, 2.0, 40.0), hydro="rpy", wall=True,
                       seed=7, dt=0.05)
    wall = rng.random((3, 3))
    path = tmp_path / "run.h5"
    data = {"slab": [], "kymo": [], "vbar": [], "ncoll": [], "pos": [], "vel": []}
    with RunWriter.create(path, params, sample_every=6, dt_sample=0.3, position_every=5,
                          n_slabs=N_SLABS, n_bins=N_BINS, wall_positions=wall,
                          t_end=7.2, author="tester") as w:
        for i in range(25):
            row = (rng.random(N_SLABS), rng.random(N_BINS), rng.random(), 3 * i)
            w.add_sample(6 * i, i * 0.3, *row)
            for key, x in zip(("slab", "kymo", "vbar", "ncoll"), row):
                data[key].append(x)
            if i % 5 == 0:
                x, v = rng.random((5, 3)), rng.normal(size=(5, 3))
                w.add_frame(6 * i, i * 0.3, x, v)
                data["pos"].append(x)
                data["vel"].append(v)
            if i % 10 == 9:
                state = _state(i, rng)
                w.flush(state, time=i * 0.3, step=6 * i)
        w.flush(state, time=24 * 0.3, step=6 * 24)
        w.close(complete=True)
    return path, params, wall, {k: np.array(v) for k, v in data.items()}, state


def test_round_trip_every_field(written):
    path, params, wall, d, state = written
    with open_run(path) as rf:
        assert rf.params == params
        assert rf.granviz_version == granviz.__version__
        assert rf.schema_version == SCHEMA_VERSION
        assert rf.complete and rf.t_end == 7.2
        assert (rf.n_samples, rf.n_frames) == (25, 5)
        # projected for t_end = 7.2: 25 samples, 5 frames, 3 wall spheres
        projected = projected_file_bytes(5, N_SLABS, N_BINS, 25, 1, 5, np.float64,
                                         n_wall=3)["total"]
        assert rf.sampling == {"dt_sample": 0.3, "sample_every": 6, "position_every": 5,
                               "n_slabs": N_SLABS, "n_bins": N_BINS, "slab_rule": "count",
                               "kymograph_rule": "volume", "kymograph_every": 1,
                               "slab_dtype": "float64", "projected_bytes": projected}
        np.testing.assert_array_equal(rf.box, [6.0, 2.0, 40.0])
        np.testing.assert_array_equal(rf.slab_density, d["slab"])
        np.testing.assert_array_equal(rf.kymograph, d["kymo"])
        np.testing.assert_array_equal(rf.v_bar, d["vbar"])
        np.testing.assert_array_equal(rf.n_collisions, d["ncoll"])
        np.testing.assert_array_equal(rf.positions, d["pos"])
        np.testing.assert_array_equal(rf.velocities, d["vel"])
        np.testing.assert_array_equal(rf.wall_positions, wall)
        np.testing.assert_array_equal(rf.sample_steps, 6 * np.arange(25))
        np.testing.assert_array_equal(rf.sample_times, np.arange(25) * 0.3)
        np.testing.assert_array_equal(rf.frame_times, np.arange(0, 25, 5) * 0.3)
        assert rf.checkpoint_time == 24 * 0.3
        ck = rf.checkpoint
    assert ck.keys() == state.keys()
    for key in ("xz", "v"):
        np.testing.assert_array_equal(ck[key], state[key])
    assert ck["step_count"] == state["step_count"] and isinstance(ck["step_count"], int)
    assert ck["st"] == math.inf and ck["flag"] is state["flag"]
    assert ck["name"] == "sd-ünï" and ck["nothing"] is None
    np.testing.assert_array_equal(ck["nested"]["ids"], state["nested"]["ids"])
    assert ck["nested"]["ids"].dtype == np.int32 and ck["nested"]["c"] == 1 + 2j


def test_h5md_layout(written):
    path, params, wall, d, _ = written
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["h5md"].attrs["version"], [1, 1])
        assert f["h5md/author"].attrs["name"] == "tester"
        assert f["h5md/creator"].attrs["name"] == "granviz"
        assert f["h5md/creator"].attrs["version"] == granviz.__version__
        box = f["particles/all/box"]
        assert box.attrs["dimension"] == 3
        assert [b.decode() for b in box.attrs["boundary"]] == ["periodic"] * 3
        np.testing.assert_array_equal(box["edges/value"][:], np.tile([6.0, 2.0, 40.0], (5, 1)))
        for name, shape in (("position", (5, 5, 3)), ("velocity", (5, 5, 3))):
            g = f[f"particles/all/{name}"]
            assert g["value"].shape == shape and g["value"].maxshape[0] is None
            assert g["step"].shape == g["time"].shape == (5,)
            assert g["step"].dtype.kind == "i" and g["time"].dtype == np.float64
            # chunked by bytes: one chunk is at most CHUNK_BYTES, and at least half of it
            nbytes = np.prod(g["value"].chunks) * g["value"].dtype.itemsize
            assert CHUNK_BYTES // 2 < nbytes <= CHUNK_BYTES
        # H5MD allows one step/time pair shared by hard links
        pos, vel = f["particles/all/position"], f["particles/all/velocity"]
        assert vel["step"].id == pos["step"].id and vel["time"].id == pos["time"].id
        obs = f["observables"]
        for name, shape in (("slab_density", (25, N_SLABS)), ("kymograph", (25, N_BINS)),
                            ("v_bar", (25,)), ("n_collisions", (25,))):
            assert obs[f"{name}/value"].shape == shape
            assert obs[f"{name}/step"].id == obs["slab_density/step"].id
        assert obs["slab_density"].attrs["slab_height"] == 2.0  # 40 / 20
        np.testing.assert_array_equal(f["particles/wall/position"][()], wall)
        p = f["parameters"].attrs
        assert p["schema"] == SCHEMA and p["schema_version"] == SCHEMA_VERSION
        assert p["granviz_version"] == granviz.__version__
        assert {fl.name for fl in fields(SimParams)} <= set(p.keys())
        assert p["time_unit"] == "a/U0"


def test_mdanalysis_reads_our_positions(written):
    path, params, wall, d, _ = written
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no guessing or unit warnings either
        u = mdanalysis_universe(path)
    assert len(u.atoms) == params.n and len(u.trajectory) == 5
    for ts in u.trajectory:
        # MDAnalysis keeps float32 coordinates
        np.testing.assert_array_equal(ts.positions, d["pos"][ts.frame].astype(np.float32))
        np.testing.assert_array_equal(ts.velocities, d["vel"][ts.frame].astype(np.float32))
        np.testing.assert_allclose(ts.dimensions, [6.0, 2.0, 40.0, 90.0, 90.0, 90.0])
        assert ts.time == pytest.approx(ts.frame * 5 * 0.3, abs=1e-12)
    u.trajectory.close()


def test_existing_file_needs_force(written):
    path, params, *_ = written
    size = path.stat().st_size
    with pytest.raises(RunFileError, match="exists; pass --force"):
        RunWriter.create(path, params, sample_every=6, dt_sample=0.3, position_every=1)
    assert path.stat().st_size == size
    RunWriter.create(path, params, sample_every=6, dt_sample=0.3, position_every=1,
                     force=True).close()
    with open_run(path) as rf:
        assert rf.n_samples == 0 and rf.checkpoint is None


def test_append_drops_rows_past_the_checkpoint(written):
    path, *_ = written
    with RunWriter.append(path)[0] as w:  # rows of a flush that carried no checkpoint
        for i in range(25, 28):
            w.add_sample(6 * i, 0.3 * i, np.zeros(N_SLABS), np.zeros(N_BINS), 0.0, 0)
        w.flush()
    with open_run(path) as rf:
        assert rf.n_samples == 28 and not rf.complete
    w, ck = RunWriter.append(path)
    with w:
        assert (w.n_samples, w.n_frames) == (25, 5) and ck["step_count"] == 6 * 19
    with open_run(path) as rf:
        assert rf.n_samples == 25 and rf.slab_density.shape == (25, N_SLABS)


def test_sigkill_keeps_everything_up_to_the_last_flush(tmp_path):
    """Rows added after the last flush are lost, rows before it are all there."""
    path = tmp_path / "killed.h5"
    code = textwrap.dedent(f"""
        import os, signal, numpy as np
        from sim import SimParams
        from granviz.runs.runfile import RunWriter
        w = RunWriter.create({str(path)!r}, SimParams(n=3, hydro="none"),
                             sample_every=6, dt_sample=0.3, position_every=2)
        for i in range(40):
            w.add_sample(6 * i, 0.3 * i, np.full(20, i), np.full(80, i), 1.0, i)
            if i % 2 == 0:
                w.add_frame(6 * i, 0.3 * i, np.full((3, 3), i), np.zeros((3, 3)))
            if i == 29:
                w.flush({{"i": np.arange(i)}}, time=0.3 * i, step=6 * i)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    with open_run(path) as rf:
        assert (rf.n_samples, rf.n_frames) == (30, 15) and not rf.complete
        np.testing.assert_array_equal(rf.slab_density[:, 0], np.arange(30))
        np.testing.assert_array_equal(rf.positions[:, 0, 0], np.arange(0, 30, 2))
        np.testing.assert_array_equal(rf.checkpoint["i"], np.arange(29))


def test_kill_between_the_two_phases_of_a_flush_keeps_the_previous_flush(tmp_path):
    """Phase 1 (rows + checkpoint slot) done, commit record not: the old flush stands."""
    path = tmp_path / "torn.h5"
    code = textwrap.dedent(f"""
        import os, signal, numpy as np
        from sim import SimParams
        from granviz.runs.runfile import RunWriter
        w = RunWriter.create({str(path)!r}, SimParams(n=3, hydro="none"),
                             sample_every=6, dt_sample=0.3, position_every=1)
        for i in range(12):
            w.add_sample(6 * i, 0.3 * i, np.full(20, i), np.full(80, i), 1.0, i)
            w.add_frame(6 * i, 0.3 * i, np.full((3, 3), i), np.zeros((3, 3)))
            if i in (4, 8):
                w.flush({{"x": np.full(4, i)}}, time=0.3 * i, step=6 * i)
            if i == 4:  # die right after phase 1 of the next flush
                RunWriter._write_commit = lambda self: os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    with open_run(path) as rf:
        assert (rf.n_samples, rf.n_frames) == (5, 5)
        np.testing.assert_array_equal(rf.checkpoint["x"], np.full(4, 4))
        assert rf.checkpoint_time == 0.3 * 4
        assert rf.h5["observables/slab_density/value"].shape[0] == 9  # phase 1 did write
    w, ck = RunWriter.append(path)
    with w:
        np.testing.assert_array_equal(ck["x"], np.full(4, 4))
    with open_run(path) as rf:
        assert rf.h5["observables/slab_density/value"].shape[0] == 5


def _truncated(tmp_path, written_path):
    data = written_path.read_bytes()
    p = tmp_path / "truncated.h5"
    p.write_bytes(data[: len(data) // 3])
    return p


@pytest.mark.parametrize("kind,match", [
    ("missing", "no such file"),
    ("text", "not an HDF5 file"),
    ("truncated", "damaged or truncated"),
    ("foreign", "not a granviz run file"),
    ("newer", "newer than this granviz"),
    ("directory", "is a directory"),
])
def test_bad_files_give_one_clear_error(tmp_path, written, kind, match):
    path = written[0]
    if kind == "missing":
        p = tmp_path / "nope.h5"
    elif kind == "text":
        p = tmp_path / "notes.h5"
        p.write_text("just some text\n" * 50)
    elif kind == "truncated":
        p = _truncated(tmp_path, path)
    elif kind == "foreign":
        p = tmp_path / "foreign.h5"
        with h5py.File(p, "w") as f:
            f["particles/all/position/value"] = np.zeros((1, 2, 3))
    elif kind == "newer":
        p = path
        with h5py.File(p, "r+") as f:
            f["parameters"].attrs["schema_version"] = SCHEMA_VERSION + 1
    else:
        p = tmp_path
    with pytest.raises(RunFileError, match=match) as info:
        RunFile(p)
    msg = str(info.value)
    assert "\n" not in msg and os.fspath(p) in msg
    with pytest.raises(RunFileError):
        RunWriter.append(p)
