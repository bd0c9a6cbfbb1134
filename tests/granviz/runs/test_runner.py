"""The run loop and granviz run: trajectories, crashes, resume, batching (granviz.runs.runner)."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from granviz import cli
from granviz.analysis.density import kymograph, slab_density
from granviz.runs.runfile import open_run
from granviz.runs.runner import run_to_file
from sim import SimParams, Simulation

# The `granviz` console script, run by this interpreter. (``python -m granviz.cli``
# would load cli.py twice, as __main__ and as granviz.cli, with two CommandErrors.)
GRANVIZ = [sys.executable, "-c", "import sys; from granviz.cli import main; sys.exit(main())"]


def _granviz(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def _wait_for_flushes(path, proc, n, timeout=120.0):
    """Wait until the file's mtime changed n times (flushes write it), return the times."""
    stamps, last = [], None
    t_stop = time.monotonic() + timeout
    while len(stamps) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < t_stop, "the run never flushed"
        try:
            m = os.stat(path).st_mtime_ns
        except FileNotFoundError:
            m = None
        if m is not None and m != last:
            stamps.append(time.monotonic())
            last = m
        time.sleep(0.002)
    return stamps


def _wait_for_checkpoint(path, proc, t_min, timeout=120.0):
    """Wait until the run file holds a checkpoint past t_min (a real flush).

    Counting mtime changes alone is not enough: creating the file changes
    it several times before the first flush of the run proper. The file is
    read while it is written, which can fail now and then: retry.
    """
    t_stop = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < t_stop, "the run never flushed past t_min"
        try:
            with open_run(path, locking=False) as rf:
                if rf.checkpoint_time > t_min:
                    return
        except Exception:  # noqa: BLE001 - a file in the middle of a write
            pass
        time.sleep(0.01)


def test_run_stores_the_simulated_trajectory(tmp_path, capsys):
    out = tmp_path / "b.h5"
    code, stdout, err = _granviz(capsys, "run", "--preset", "b", "--hydro", "none", "--wall",
                                 "--seed", 3, "--dt", 0.05, "--t-end", 6, "--out", out, "--no-progress")
    assert code == 0, err
    assert "t = 6 a/U0" in stdout and "120 steps" in stdout and "V-bar" in stdout
    assert f"collisions {0}" not in stdout
    params = SimParams.preset("b", hydro="none", wall=True, seed=3, dt=0.05)
    sim = Simulation(params)
    frames, vels, slabs, kymo, vbar, ncoll = [], [], [], [], [], []
    for i in range(21):
        if i:
            sim.step(6)
        if i % 5 == 0:
            frames.append(sim.positions)
            vels.append(sim.velocities)
        z = sim.positions[:, 2]
        slabs.append(slab_density(z, 80.0))
        kymo.append(kymograph(z[None], 80.0)[0])
        vbar.append(-np.mean(sim.velocities[:, 2]))
        ncoll.append(sim.n_collisions)
    with open_run(out) as rf:
        assert rf.params == params and rf.complete
        np.testing.assert_array_equal(rf.positions, np.array(frames))
        np.testing.assert_array_equal(rf.velocities, np.array(vels))
        np.testing.assert_array_equal(rf.v_bar, np.array(vbar))
        np.testing.assert_array_equal(rf.n_collisions, np.array(ncoll))
        assert ncoll[-1] > 0  # spheres falling beside the wall hit it
        np.testing.assert_array_equal(rf.slab_density, np.array(slabs))
        np.testing.assert_array_equal(rf.kymograph, np.array(kymo))
        np.testing.assert_array_equal(rf.wall_positions, sim.wall_positions)
        assert len(rf.wall_positions) > 0
        np.testing.assert_array_equal(rf.sample_times, np.arange(21) * 0.3)


def test_sigkill_mid_run_then_resume_is_bitwise_the_uninterrupted_run(tmp_path):
    out = tmp_path / "killed.h5"
    opts = ["--position-every", "0.6", "--flush-every", "3"]
    proc = subprocess.Popen(GRANVIZ + ["run", "--preset", "b", "--hydro", "rpy", "--seed", "5",
                                       "--t-end", "100000", "--out", str(out), "--no-progress"]
                            + opts, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_for_checkpoint(out, proc, 3.0)  # at least one flush of the run proper
        _wait_for_flushes(out, proc, 4)
        # any moment will do, even inside a flush (two-phase commit, granviz.runs.runfile)
        time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL

    with open_run(out) as rf:  # readable, holds everything up to the last flush
        assert not rf.complete
        ns, nf = rf.n_samples, rf.n_frames
        t_ck = rf.checkpoint_time
        assert ns >= 11 and (ns - 1) % 10 == 0  # flushes every 10 samples
        assert t_ck == pytest.approx((ns - 1) * 0.3, abs=1e-9)
        assert nf == (ns - 1) // 2 + 1
        assert rf.checkpoint["step_count"] == round(0.3 / SimParams().dt) * (ns - 1)

    t2 = round(t_ck + 6.0, 6)
    res = subprocess.run(GRANVIZ + ["run", "--resume", str(out), "--t-end", str(t2),
                                    "--no-progress"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert f"resumed at t = {t_ck:g}" in res.stdout

    ref = tmp_path / "ref.h5"
    params = SimParams.preset("b", hydro="rpy", seed=5)
    r = run_to_file(params, t2, ref, position_every=0.6, flush_every=3.0, progress=False)
    assert r.complete and r.n_collisions > 0  # spheres did interact
    with open_run(out) as a, open_run(ref) as b:
        assert a.complete and a.params == b.params
        assert a.n_samples == b.n_samples == round(t2 / 0.3) + 1
        for name in ("positions", "velocities", "frame_steps", "frame_times", "slab_density",
                     "kymograph", "v_bar", "n_collisions", "sample_times", "sample_steps"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        ca, cb = a.checkpoint, b.checkpoint
        assert ca.keys() == cb.keys()
        for k in ca:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)


def test_sigkill_then_resume_is_bitwise_with_a_strided_compact_file(tmp_path):
    """The long-pipe storage (compact slab counts, a kymograph row every 7
    samples, frames every 11: neither divides the flush interval of 10) resumes
    after SIGKILL bitwise as the uninterrupted run."""
    out = tmp_path / "killed.h5"
    grid = ("SamplingGrid(position_every=3.3, kymograph_every=2.1, compact_slabs=True, "
            "flush_every=3.0)")
    code = ("from granviz.runs.runner import run_to_file; "
            "from granviz.runs.sampling import SamplingGrid; from sim import SimParams; "
            "run_to_file(SimParams.preset('b', hydro='rpy', seed=6), 100000.0, "
            f"{str(out)!r}, grid={grid}, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        _wait_for_checkpoint(out, proc, 3.0)
        _wait_for_flushes(out, proc, 4)
        time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    with open_run(out) as rf:
        ns, t_ck = rf.n_samples, rf.checkpoint_time
        assert not rf.complete and (ns - 1) % 10 == 0 and ns >= 11
        assert rf.n_kymograph_rows == -(-ns // 7) and rf.n_frames == -(-ns // 11)
    t2 = round(t_ck + 6.3, 6)
    res = run_to_file(None, t2, out, resume=True, progress=False)
    assert res.complete and res.resumed_from == pytest.approx(t_ck)
    ref = tmp_path / "ref.h5"
    from granviz.runs.sampling import SamplingGrid
    run_to_file(SimParams.preset("b", hydro="rpy", seed=6), t2, ref, progress=False,
                grid=SamplingGrid(position_every=3.3, kymograph_every=2.1, compact_slabs=True,
                                  flush_every=3.0))
    with h5py.File(out, "r") as a, h5py.File(ref, "r") as b:
        names = []
        a.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        assert "observables/kymograph/time" in names and len(names) > 15
        for n in names:
            if n.startswith("granviz/"):
                continue  # the commit counts flushes, the slots alternate: checked below
            np.testing.assert_array_equal(a[n][()], b[n][()], err_msg=n)
        assert a["observables/slab_density/value"].dtype == np.uint8
    with open_run(out) as a, open_run(ref) as b:
        ca, cb = a.checkpoint, b.checkpoint
        assert ca.keys() == cb.keys()
        for k in ca:
            np.testing.assert_array_equal(ca[k], cb[k], err_msg=k)


def test_sigint_flushes_and_closes_cleanly(tmp_path):
    out = tmp_path / "int.h5"
    proc = subprocess.Popen(GRANVIZ + ["run", "--preset", "a", "--hydro", "none",
                                       "--t-end", "100000", "--out", str(out),
                                       "--flush-every", "30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_checkpoint(out, proc, 0.0)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "a/U0/s" in stderr  # the progress bar's rate
    assert "granviz run --resume" in stdout
    with open_run(out) as rf:
        assert not rf.complete
        # the stop was flushed with its own checkpoint: nothing after it, nothing lost
        assert rf.checkpoint["step_count"] == round(0.3 / SimParams().dt) * (rf.n_samples - 1)
        assert rf.checkpoint_time == pytest.approx(rf.sample_times[-1], abs=1e-9)
        assert rf.n_samples > 1


def test_existing_output_is_kept_without_force(tmp_path, capsys):
    out = tmp_path / "x.h5"
    args = ["run", "--preset", "d", "--hydro", "none", "--t-end", "0.6", "--out", out,
            "--no-progress"]
    assert _granviz(capsys, *args)[0] == 0
    before = out.read_bytes()
    code, _, err = _granviz(capsys, *args, "--seed", 1)
    assert code == 2 and "exists; pass --force" in err and err.count("\n") == 1
    assert out.read_bytes() == before
    assert _granviz(capsys, *args, "--seed", 1, "--force")[0] == 0
    with open_run(out) as rf:
        assert rf.params.seed == 1 and rf.params.n == 15


def test_batched_loop_writes_the_per_sample_file(tmp_path):
    """Without a callback the loop steps chunks of samples in one compiled
    call; the file is bitwise the one the per-sample loop (taken when a
    callback is given) writes: every dataset, rows, frames and checkpoint."""

    params = SimParams.preset("b", seed=4, n=16)
    seen = []
    run_to_file(params, 90.0, tmp_path / "one.h5", progress=False, flush_every=30.0,
                callback=lambda sim, i: seen.append(i))
    run_to_file(params, 90.0, tmp_path / "batch.h5", progress=False, flush_every=30.0)
    assert seen == list(range(0, 301))  # sample 0 is the initial configuration

    def datasets(path):
        out = {}
        with h5py.File(path, "r") as f:
            f.visititems(lambda name, obj: out.__setitem__(name, obj[()])
                         if isinstance(obj, h5py.Dataset) else None)
        return out

    a, b = datasets(tmp_path / "one.h5"), datasets(tmp_path / "batch.h5")
    assert a.keys() == b.keys() and len(a) > 20
    for k in a:
        assert np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k


def test_a_failed_solve_with_no_sample_in_its_chunk_raises_the_hydro_error(tmp_path):
    """A terminal-velocity solve that fails in the first step of a chunk leaves
    no sample in it: the HydroError must reach the caller (it was hidden by a
    ValueError about an empty sample batch), and the samples written before
    it stay readable."""
    from sim.linalg import HydroError

    params = SimParams.preset("b", seed=4, n=16).replace(hydro_every=1)

    def break_at_sample_5(sim, i):
        if i == 5:  # a negative self mobility makes the next factorisation fail
            args = list(sim._kernel_args)
            args[7] = -1.0
            sim._kernel_args = tuple(args)

    path = tmp_path / "broken.h5.part"
    with pytest.raises(HydroError, match="not positive definite"):
        run_to_file(params, 30.0, path, progress=False, callback=break_at_sample_5)
    with open_run(path) as rf:
        assert rf.n_samples == 6 and not rf.complete  # samples 0-5, before the failure
