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
from granviz.checks import json_safe
from granviz.runs.runfile import RunFile
from granviz.studies.sweep import (SCHEMA_VERSION, load_summary, phase_diagram_figure,
                                   run_sweep, summarize_sweep, summary_markdown, sweep_specs,
                                   write_phase_diagram_assets)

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


def _runs():
    """Three seeds of one cell; seed 2 without alpha."""
    return [{"st": 10.0, "n": 15, "seed": s, "V_c": vc, "V_bar": 0.4,
             "V_c_over_V_bar": vc / 0.4, "alpha": a, "f_c_over_f0": 1.0, "f_s_over_f0": 2.0,
             "largest_cluster_fraction": lcf}
            for s, vc, a, lcf in ((0, 0.1, -1.3, 0.5), (1, 0.2, -1.5, 0.6),
                                  (2, 0.3, math.nan, 0.9))]


def test_summarize_sweep_statistics():
    s = summarize_sweep(_runs(), st_values=[10.0, 0.0], n_values=[15])
    assert s["st_values"] == [0.0, 10.0] and s["schema_version"] == SCHEMA_VERSION == 2
    empty, cell = s["cells"]
    assert empty["n_seeds"] == 0 and math.isnan(empty["alpha"]["mean"])
    assert math.isnan(empty["largest_cluster_fraction"]["mean"])
    assert cell["V_c"]["mean"] == pytest.approx(0.2)
    assert cell["V_c"]["err"] == pytest.approx(0.1 / math.sqrt(3))  # std 0.1, 3 seeds
    assert cell["alpha"]["mean"] == pytest.approx(-1.4) and cell["alpha"]["n"] == 2
    assert cell["alpha"]["err"] == pytest.approx(np.std([-1.3, -1.5], ddof=1) / math.sqrt(2))
    # 0.5, 0.6, 0.9: mean 2/3, sample std sqrt(0.0433...) = 0.2082, / sqrt(3) = 0.1202
    lcf = cell["largest_cluster_fraction"]
    assert lcf["mean"] == pytest.approx(2 / 3) and lcf["n"] == 3
    assert lcf["err"] == pytest.approx(math.sqrt(((0.5 - 2 / 3) ** 2 + (0.6 - 2 / 3) ** 2
                                                  + (0.9 - 2 / 3) ** 2) / 2) / math.sqrt(3))
    md = summary_markdown(s)
    assert ("| 10 | 15 | 3 | 0.200 ± 0.058 | 0.400 ± 0.000 | 0.50 ± 0.14 | -1.40 ± 0.10 "
            "| 0.67 ± 0.12 |") in md
    assert "| 0 | 15 | 0 | n/a | n/a | n/a | n/a | n/a |" in md
    fig = phase_diagram_figure(s)
    assert len(fig.axes) == 6  # three maps, three colour bars
    assert [ax.get_title() for ax in fig.axes[:3]] == [
        r"$\alpha$ (slope of S(f))", r"$V_c / \bar V$", "largest-cluster fraction"]
    texts = [t.get_text() for t in fig.axes[2].texts]
    assert texts == ["n/a", "0.67\n± 0.12"]


def test_old_summaries_without_the_cluster_fraction_read_as_nan(tmp_path):
    # runs of a version-1 sweep: no largest_cluster_fraction field
    old_runs = [{k: v for k, v in r.items() if k != "largest_cluster_fraction"} for r in _runs()]
    s = summarize_sweep(old_runs)
    lcf = s["cells"][0]["largest_cluster_fraction"]
    assert math.isnan(lcf["mean"]) and math.isnan(lcf["err"]) and lcf["n"] == 0
    assert s["cells"][0]["V_c"]["mean"] == pytest.approx(0.2)
    # a version-1 summary.json (its cells without the quantity, NaN as null, inf as "inf")
    v1 = json.loads(json.dumps(json_safe(s)))
    v1["schema_version"] = 1
    v1["st_values"] = [10.0, "inf"]
    v1["cells"] = [{k: v for k, v in c.items() if k != "largest_cluster_fraction"}
                   for c in v1["cells"]]
    v1["cells"].append({"st": "inf", "n": 15, "n_seeds": 0, "seeds": [],
                        "V_c": {"mean": None, "err": None, "values": [], "n": 0}})
    (tmp_path / "summary.json").write_text(json.dumps(v1))
    old = load_summary(tmp_path)
    assert old["st_values"] == [10.0, math.inf]
    assert math.isnan(old["cells"][0]["largest_cluster_fraction"]["mean"])
    assert math.isnan(old["cells"][1]["alpha"]["mean"])
    md = summary_markdown(old)
    assert "| 10 | 15 | 3 | 0.200 ± 0.058 | 0.400 ± 0.000 | 0.50 ± 0.14 | -1.40 ± 0.10 | n/a |" in md
    assert "| inf | 15 | 0 | n/a | n/a | n/a | n/a | n/a |" in md
    fig = phase_diagram_figure(old)
    assert [t.get_text() for t in fig.axes[2].texts] == ["n/a", "n/a"]
    # a newer schema, or no sweep at all: one-line errors naming the file
    v1["schema_version"] = SCHEMA_VERSION + 1
    (tmp_path / "new.json").write_text(json.dumps(v1))
    with pytest.raises(ValueError, match="new.json: sweep summary schema_version 3"):
        load_summary(tmp_path / "new.json")
    (tmp_path / "table.json").write_text(json.dumps({"schema": "granviz.table2"}))
    with pytest.raises(ValueError, match="table.json: not a sweep summary"):
        load_summary(tmp_path / "table.json")


def test_phase_diagram_assets_are_written_whole_or_not_at_all(tmp_path):
    s = summarize_sweep(_runs(), st_values=[10.0, math.inf], n_values=[15])
    s["paths"] = {"json": "/somewhere/summary.json"}
    out = tmp_path / "assets"
    paths = write_phase_diagram_assets(s, out)
    assert sorted(os.listdir(out)) == ["phase_diagram.json", "phase_diagram.png"]
    assert (out / "phase_diagram.png").read_bytes().startswith(PNG_SIGNATURE)
    back = json.loads((out / "phase_diagram.json").read_text())
    assert "paths" not in back and back["st_values"] == [10.0, "inf"]
    assert load_summary(paths["json"])["cells"][0]["largest_cluster_fraction"]["mean"] \
        == pytest.approx(2 / 3)
    png0 = (out / "phase_diagram.png").read_bytes()
    # bad input: a ValueError and nothing touched
    with pytest.raises(ValueError, match="off its grid"):
        write_phase_diagram_assets(dict(s, n_values=[30]), out)
    with pytest.raises(ValueError, match="cannot read the sweep summary .*missing.json"):
        write_phase_diagram_assets(tmp_path / "missing.json", tmp_path / "none")
    assert not (tmp_path / "none").exists()
    assert sorted(os.listdir(out)) == ["phase_diagram.json", "phase_diagram.png"]
    assert (out / "phase_diagram.png").read_bytes() == png0
    # a write that fails (the JSON's place is taken by a directory): the error,
    # no temporary file left, the PNG whole
    bad = tmp_path / "bad"
    (bad / "phase_diagram.json").mkdir(parents=True)
    with pytest.raises(OSError):
        write_phase_diagram_assets(s, bad)
    assert sorted(os.listdir(bad)) == ["phase_diagram.json", "phase_diagram.png"]
    assert (bad / "phase_diagram.json").is_dir()
    assert (bad / "phase_diagram.png").read_bytes() == png0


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
    assert all(0.0 < c["largest_cluster_fraction"]["mean"] <= 1.0 for c in summ["cells"])
    assert "| 10 | 20 | 2 |" in (out / "summary.md").read_text()
    assert (out / "phase_diagram.png").read_bytes().startswith(PNG_SIGNATURE)


def test_sweep_uses_given_scheduler(tmp_path, capsys):
    from distributed import LocalCluster

    out = tmp_path / "sweep"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        workers = set(cluster.scheduler_info["workers"])
        assets = tmp_path / "assets"
        argv = ["sweep", "--st", "10", "--n", "8", "12", "--seeds", "1", "--out", str(out),
                "--scheduler", cluster.scheduler_address, "--t-end", str(T_END),
                "--hydro", "rpy", "--no-progress", "--assets", str(assets)]
        assert cli.main(argv) == 0
        printed = capsys.readouterr().out
        assert f"scheduler {cluster.scheduler_address}" in printed
        assert str(assets / "phase_diagram.json") in printed
        s = json.loads((out / "summary.json").read_text())
        assert s["scheduler"] == cluster.scheduler_address
        assert {r["worker"] for r in s["runs"]} <= workers
        assert [r["status"] for r in s["runs"]] == ["new", "new"]
        # the largest cluster over the spectral record's window (the last 512 of
        # 801 samples: t >= 86.7; frames every 15 a/U0, campaign.POSITION_EVERY:
        # 90, 105, ..., 240)
        assert s["schema_version"] == 2
        for r in s["runs"]:
            assert r["cluster_t_start"] == pytest.approx((801 - 512) * 0.3)
            assert r["cluster_frames"] == 11
        for c in s["cells"]:
            lcf = c["largest_cluster_fraction"]
            assert lcf["n"] == 1 and 1 / c["n"] <= lcf["mean"] <= 1.0
        assert "largest cluster" in (out / "summary.md").read_text()
        assert json.loads((assets / "phase_diagram.json").read_text())["cells"] == s["cells"]
        assert (assets / "phase_diagram.png").read_bytes().startswith(PNG_SIGNATURE)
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
    (tmp_path / "file").write_text("")
    assert cli.main(["sweep", "--st", "1", "--n", "5", "--out", str(tmp_path),
                     "--assets", str(tmp_path / "file")]) == 2
    assert "--assets" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--st", "-1", "--n", "5", "--out", str(tmp_path)])
