"""granviz sweep on a real Dask LocalCluster: worker loss, an external scheduler.

Tiny grids of short rpy runs (240 or 720 a/U0: 801 or 2401 samples, spectra
over the last 512 or 2048, the documented short-record mode).
"""

import hashlib
import json
import math
import os
import signal
import threading
import time

import numpy as np
import pytest

from granviz import cli
from granviz.runs.runfile import RunFile
from granviz.studies.sweep import (phase_diagram_figure, run_sweep, summarize_sweep,
                           summary_markdown, sweep_specs)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
T_END = 240.0
#: Longer runs for the worker-kill test (~1 s each on this machine), so that a kill
#: lands mid-run.
T_END_KILL = 720.0


def _digest(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def _complete_files(out):
    return sorted(p for p in os.listdir(out) if p.endswith(".h5"))


def test_sweep_specs_grid(tmp_path):
    specs = sweep_specs(tmp_path, [0, math.inf], [15, 30], seeds=2, hydro="rpy")
    assert len(specs) == 8
    dt = specs[0].params.dt
    assert os.path.basename(specs[0].path) == f"st0_n15_rpy_dt{dt:g}_seed0.h5"
    assert os.path.basename(specs[-1].path) == f"stinf_n30_rpy_dt{dt:g}_seed1.h5"
    assert {(s.params.st, s.params.n) for s in specs} == {(0.0, 15), (0.0, 30),
                                                          (math.inf, 15), (math.inf, 30)}
    assert all(s.params.box == (6.0, 2.0, 80.0) for s in specs)
    with pytest.raises(ValueError, match="repeat"):
        sweep_specs(tmp_path, [1, 1], [15])


def test_summarize_sweep_statistics():
    runs = [{"st": 10.0, "n": 15, "seed": s, "V_c": vc, "V_bar": 0.4, "V_c_over_V_bar": vc / 0.4,
             "alpha": a, "f_c_over_f0": 1.0, "f_s_over_f0": 2.0}
            for s, vc, a in ((0, 0.1, -1.3), (1, 0.2, -1.5), (2, 0.3, math.nan))]
    s = summarize_sweep(runs, st_values=[10.0, 0.0], n_values=[15])
    assert s["st_values"] == [0.0, 10.0]
    empty, cell = s["cells"]
    assert empty["n_seeds"] == 0 and math.isnan(empty["alpha"]["mean"])
    assert cell["V_c"]["mean"] == pytest.approx(0.2)
    assert cell["V_c"]["err"] == pytest.approx(0.1 / math.sqrt(3))  # std 0.1, 3 seeds
    assert cell["alpha"]["mean"] == pytest.approx(-1.4) and cell["alpha"]["n"] == 2
    assert cell["alpha"]["err"] == pytest.approx(np.std([-1.3, -1.5], ddof=1) / math.sqrt(2))
    md = summary_markdown(s)
    assert "| 10 | 15 | 3 | 0.200 ± 0.058 | 0.400 ± 0.000 | 0.50 ± 0.14 | -1.40 ± 0.10 |" in md
    fig = phase_diagram_figure(s)
    assert len(fig.axes) == 4  # two maps, two colour bars


def _executing(dask_worker):
    """Keys a Dask worker is running right now (run on the worker by client.run)."""
    return [ts.key for ts in dask_worker.state.executing]


def test_sweep_survives_a_killed_worker(tmp_path):
    """SIGKILL a worker process while it simulates: finished runs stay, all end complete."""
    out = tmp_path / "sweep"
    killed = {}

    def on_submit(client, futures):
        def killer():
            first_seen = {}
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                now = time.monotonic()
                for p in os.listdir(out):
                    if p.endswith(".part"):
                        first_seen.setdefault(p, now)
                done = _complete_files(out)
                # a partial file older than 0.15 s has its first checkpoint (t = 0)
                ripe = [p for p, t in first_seen.items() if now - t > 0.15
                        and os.path.exists(out / p)]
                if done and ripe:
                    # the youngest: the most simulation left, so the kill lands mid-run
                    name = max(ripe, key=first_seen.get)[:-len(".part")]
                    running = client.run(_executing)
                    owner = [w for w, keys in running.items() if any(name in k for k in keys)]
                    if owner:
                        snap = {p: _digest(out / p) for p in done}
                        pid = client.run(os.getpid, workers=owner)[owner[0]]
                        os.kill(pid, signal.SIGKILL)
                        time.sleep(0.3)  # the process is gone: its file can no longer change
                        if not os.path.exists(out / name):
                            # the run was cut mid-way (a task that finished between the
                            # look and the kill renamed its file: then try another run)
                            killed.update(pid=pid, file=name, snapshot=snap)
                        else:
                            first_seen.pop(name + ".part", None)
                time.sleep(0.02)

        threading.Thread(target=killer, daemon=True).start()

    # dt = 0.05 (half the default) makes each run last longer
    s = run_sweep(out, [0.0, 10.0], [12, 20], seeds=2, t_end=T_END_KILL, hydro="rpy", dt=0.05,
                  n_workers=2, progress=False, on_submit=on_submit)
    assert killed, "no worker was killed: the sweep finished too fast to catch one"
    assert not s["failed"]
    assert len(s["runs"]) == 8
    files = _complete_files(out)
    assert len(files) == 8 and not [p for p in os.listdir(out) if p.endswith(".part")]
    for name in files:
        with RunFile(out / name) as rf:
            assert rf.complete and rf.n_samples == 2401
    # runs finished before the kill are untouched (skipped if recomputed)
    for name, digest in killed["snapshot"].items():
        assert _digest(out / name) == digest
    # the killed run went on in another process from its checkpoint, not from scratch
    rerun = [r for r in s["runs"] if r["file"] == killed["file"]][0]
    assert rerun["worker_pid"] != killed["pid"]
    assert rerun["status"] in ("resumed", "skipped"), rerun
    # the summary
    summ = json.loads((out / "summary.json").read_text())
    assert summ["schema"] == "granviz.sweep" and len(summ["cells"]) == 4
    assert all(c["n_seeds"] == 2 for c in summ["cells"])
    assert all(math.isfinite(c["V_bar"]["mean"]) for c in summ["cells"])
    assert "| 10 | 20 | 2 |" in (out / "summary.md").read_text()
    assert (out / "phase_diagram.png").read_bytes().startswith(PNG_SIGNATURE)


def test_sweep_uses_given_scheduler(tmp_path, capsys):
    from distributed import LocalCluster

    out = tmp_path / "sweep"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        workers = set(cluster.scheduler_info["workers"])
        argv = ["sweep", "--st", "10", "--n", "8", "12", "--seeds", "1", "--out", str(out),
                "--scheduler", cluster.scheduler_address, "--t-end", str(T_END),
                "--hydro", "rpy", "--no-progress"]
        assert cli.main(argv) == 0
        printed = capsys.readouterr().out
        assert f"scheduler {cluster.scheduler_address}" in printed
        s = json.loads((out / "summary.json").read_text())
        assert s["scheduler"] == cluster.scheduler_address
        assert {r["worker"] for r in s["runs"]} <= workers
        assert [r["status"] for r in s["runs"]] == ["new", "new"]
        # the cluster stays up for its owner; a second sweep skips both runs
        assert cli.main(argv) == 0
        s2 = json.loads((out / "summary.json").read_text())
        assert [r["status"] for r in s2["runs"]] == ["skipped", "skipped"]
        assert s2["cells"][0]["V_bar"]["mean"] == s["cells"][0]["V_bar"]["mean"]
        assert len(cluster.scheduler_info["workers"]) == 1


def test_cli_sweep_bad_input(tmp_path, capsys):
    assert cli.main(["sweep", "--st", "1", "--n", "5", "--out", str(tmp_path),
                     "--scheduler", "tcp://127.0.0.1:9", "--workers", "2"]) == 2
    assert "--workers" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--st", "-1", "--n", "5", "--out", str(tmp_path)])
