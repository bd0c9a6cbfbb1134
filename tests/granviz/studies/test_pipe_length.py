"""The pipe-length study: its plan, the band count, the summary and verdict, and the
whole ``granviz study pipe-length`` command on tiny pipes (a real Dask LocalCluster of
2 workers, real HDF5 files, a rerun that skips, a partial file that is resumed).

Tiny pipes: Lz = 40 and 48 (N = 15, 18), rpy at dt = 0.3, records of 60 a/U0
(200 samples) after a 6 a/U0 transient.
"""

import hashlib
import itertools
import json
import math
import os
import signal

import numpy as np
import pytest

from granviz import cli
from granviz.runs.runfile import RunFile
from granviz.studies.pipe_length import (
    DENSITY,
    cost_per_sample,
    count_bands,
    fft_size,
    pipe_grid,
    pipe_length_markdown,
    pipe_length_plan,
    pipe_length_specs,
    planned_vc,
    record_time,
    summarize_pipe_length,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TINY = ["--lengths", "40", "48", "--st", "10", "--seeds", "2", "--t-record", "60",
        "--t-skip", "6", "--hydro", "rpy", "--dt", "0.3", "--workers", "2", "--no-progress"]


def _digest(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def test_plan_slabs_bins_stride_and_record(tmp_path):
    specs = pipe_length_specs(tmp_path, lengths=[80, 640], st_values=[10, 100], seeds=3,
                              overrides={"hydro": "rpy"})
    assert len(specs) == 12
    by = {(s.st, s.lz, s.seed): s for s in specs}
    s = by[(10.0, 640.0, 2)]
    assert s.params.n == 240 and tuple(s.params.box) == (6.0, 2.0, 640.0)
    assert s.grid.n_slabs == 160 and s.grid.n_bins == 640  # 4 a slabs, 1 a bins
    assert s.grid.compact_slabs and s.storage.slab_dtype == "uint8"
    assert s.storage.fits and s.storage.projected_bytes <= 1e9
    assert s.grid.budget_bytes == 1e9 and s.grid.position_every == 15.0
    # 25 920 a/U0 of record (4 x 640 / 0.1028, the planned V_c): the kymograph
    # fits at every sample
    assert s.grid.kymograph_every is None
    # the paper's cell keeps every row, frames every 15 a/U0 (the reproduce runs')
    s80 = by[(10.0, 80.0, 0)]
    assert s80.grid.kymograph_every is None and s80.grid.position_every == 15.0
    # f0 <= f_c / 4 with the planned V_c: T_rec >= 4 Lz / V_c
    rec = s.t_end - s.t_skip
    assert rec >= 4 * 640 / s.vc_planned
    # 4 x 640 / 0.1028 / 0.3 = 83 009.9 samples: the next even 5-smooth number is
    # 86 400 = 2^7 3^3 5^2 (+4.1 %; 82 944 is below)
    assert round(rec / 0.3) == 86400 == fft_size(83010)
    assert fft_size(round(rec / 0.3)) == round(rec / 0.3)  # even, no prime factor > 5
    # 4 x 640 / 0.211 / 0.3 = 40442.3 samples: the next even 5-smooth number, 40500
    assert record_time(640, 100.0, vc_guess={100.0: 0.211}) == pytest.approx(40500 * 0.3)
    assert [fft_size(n) for n in (1, 7, 13, 40443, 900926)] == [2, 8, 16, 40500, 911250]
    assert s.path.endswith("st10_lz640_seed2.h5")
    assert s.params.n == DENSITY * 640


def test_planned_vc_follows_the_measured_coarsening_conservatively():
    # measured (assets/pipe_length.json, 3 seeds): St' = 10 means 0.0972, 0.1023,
    # 0.1033 at Lz = 80, 160, 320, slowest seeds 0.0857, 0.1004, 0.1028; St' = 100
    # means 0.2105, 0.1412, 0.1013, slowest at 320 0.1008
    assert planned_vc(80, 10)[0] == 0.0857 and planned_vc(40, 10)[0] == 0.0857
    assert planned_vc(160, 10)[0] == 0.1004
    # St' = 10's V_c rises with Lz (plugs): the rise is not extrapolated
    assert planned_vc(640, 10)[0] == 0.1028 and planned_vc(1280, 10)[0] == 0.1028
    assert "x (Lz / 320)^-0.00" in planned_vc(1280, 10)[1]
    b100 = math.log(0.2105 / 0.1412) / math.log(2.0)  # the steeper of 0.58 and 0.48
    assert planned_vc(1280, 100)[0] == pytest.approx(0.1008 * 4.0 ** -b100, rel=1e-12)
    assert "x (Lz / 320)^-0.58" in planned_vc(1280, 100)[1]
    # an St' not measured takes the smaller plan
    assert planned_vc(320, 30)[0] == min(planned_vc(320, 10)[0], planned_vc(320, 100)[0])
    # conservative: below every measured seed mean, and falling with Lz at St' = 100
    for st, lz, mean in ((10, 80, 0.0972), (10, 160, 0.1023), (10, 320, 0.1033),
                         (100, 320, 0.1013)):
        assert planned_vc(lz, st)[0] < mean
    v = [planned_vc(lz, 100)[0] for lz in (80, 160, 320, 640, 1280)]
    assert all(a > b for a, b in itertools.pairwise(v))


def test_plan_of_the_whole_study_fits_the_budget_up_to_1280(tmp_path):
    # the minimum records (f0 <= f_c / 4) alone: no longer record where time allows
    plan = pipe_length_plan(tmp_path, lengths=[80, 160, 320, 640, 1280, 2560], seeds=3,
                            f0_target=4.0)
    assert plan["upgraded"] == []
    rows = {(r["st"], r["lz"]): r for r in plan["rows"]}
    assert len(rows) == 12
    for (st, lz), r in rows.items():
        # f0 <= f_c / 4 for the planned V_c
        assert r["f_c_over_f0_planned"] >= 4.0 - 1e-9
        # St' = 10 at 2560 fits by a hair (998 MB), St' = 100's longer record does not
        assert r["fits"] == (lz < 2560 or st == 10.0)
        if r["fits"]:
            assert r["projected_bytes"] <= 1e9 and r["slab_dtype"] in ("uint8", "uint16")
    # a kymograph row at every 3rd sample keeps St' = 10 at 1280 under 1 GB
    assert rows[(10.0, 1280.0)]["kymograph_every"] == 3
    assert rows[(10.0, 2560.0)]["projected_bytes"] > 0.99e9
    assert sorted(plan["refused"]) == ["st100_lz2560"]
    # the wall time is the measured cost per sample times the samples
    r = rows[(100.0, 640.0)]
    assert r["wall_s_per_run"][0] == pytest.approx(cost_per_sample(640, 100)[0] * 1e-3
                                                   * (r["n_samples"] - 1))
    # COST_MS_PER_SAMPLE (its comment: windows of Simulation.step at the auto
    # settings; at 640 whole study runs, seeds 1 and 2)
    assert cost_per_sample(640, 100) == pytest.approx((477 / 133001e-3, 1081 / 133001e-3),
                                                      rel=3e-3)
    assert cost_per_sample(1280, 10)[1] == pytest.approx(52.0)  # the saved plug
    # between measured lengths: log-log, so St' = 10 at 905 (half-way in log Lz)
    # is the geometric mean of 640's 4.77 and 1280's 52
    assert cost_per_sample(640 * 2 ** 0.5, 10)[1] == pytest.approx((4.77 * 52.0) ** 0.5)
    assert plan["wall_s"][0] <= plan["total_core_s"][0] <= 2 * plan["wall_s"][0] + 1e-6
    assert plan["over_time"] == [] and not plan["time_note"]  # no time budget asked


def test_time_budget_leaves_out_the_costliest_cells_and_says_so(tmp_path):
    from granviz.studies.pipe_length import fit_time_budget, run_cost_s
    plan = pipe_length_plan(tmp_path, lengths=[80, 160, 320, 640, 1280], seeds=3, hours=1.0)
    # the plugs of long pipes (COST_MS_PER_SAMPLE): 2.5-3 h per run at Lz = 1280;
    # Lz = 640 (0.12 and 0.30 h per run, measured) fits
    over = ["st100_lz1280", "st10_lz1280"]
    assert plan["over_time"] == over
    assert plan["wall_s"][1] <= 3600.0
    note = plan["time_note"]
    assert "St' = 10, Lz = 1280" in note and "St' = 100, Lz = 1280" in note
    assert "Lz = 640" not in plan["time_note"]
    rows = {r["key"]: r for r in plan["rows"]}
    assert rows["st10_lz1280"]["over_time"] and not rows["st100_lz640"]["over_time"]
    # the costliest cells go first, and no more than needed: with 6 h the
    # cheaper of them (St' = 10, Lz = 1280: 2.51 h per run) fits again
    specs = pipe_length_specs(tmp_path, lengths=[80, 160, 320, 640, 1280], seeds=3)
    kept, dropped = fit_time_budget(specs, 1.0, 2)
    assert set(dropped) == set(over)
    assert len(kept) == len(specs) - 6
    _, dropped_6h = fit_time_budget(specs, 6.0, 2)
    assert list(dropped_6h) == ["st100_lz1280"]
    kept2, dropped2 = fit_time_budget(specs, 10_000.0, 2)
    assert dropped2 == {} and len(kept2) == len(specs)
    costliest_kept = max(run_cost_s(s)[1] for s in kept)
    assert costliest_kept < min(d["s_per_run"] for d in dropped.values())
    with pytest.raises(ValueError, match="hours must be a positive"):
        fit_time_budget(specs, 0.0, 2)


def test_records_for_f_c_over_8_where_the_hour_allows_cheapest_first(tmp_path):
    from granviz.studies.pipe_length import plan_markdown, run_cost_s, upgrade_records
    plan = pipe_length_plan(tmp_path, lengths=[80, 160, 320, 640, 1280], seeds=3, hours=1.0)
    rows = {r["key"]: r for r in plan["rows"]}
    # 1280 is left out; 80-320 take f0 <= f_c / 8; at 640 the longer records would
    # not fit the hour (St' = 10 alone adds 3 x 0.12 h of the slowest cost)
    assert plan["over_time"] == ["st100_lz1280", "st10_lz1280"]
    assert plan["upgraded"] == sorted(f"st{st}_lz{lz}" for st in (10, 100)
                                      for lz in (80, 160, 320))
    for key, r in rows.items():
        assert r["f0_factor"] == (8.0 if key in plan["upgraded"] else 4.0)
        assert r["f_c_over_f0_planned"] >= r["f0_factor"] - 1e-9
    assert plan["wall_s"][1] <= 3600.0
    assert "| 8 |" in plan_markdown(plan) and "f0 <= f_c /" in plan_markdown(plan)
    # with no time budget every cell whose longer file fits takes it
    free = pipe_length_plan(tmp_path, lengths=[80, 640], seeds=1)
    assert free["upgraded"] == ["st100_lz640", "st100_lz80", "st10_lz640", "st10_lz80"]
    # cheapest extra first: with room for one more cell, the cheaper 640 cell wins
    specs4 = pipe_length_specs(tmp_path, lengths=[640], seeds=1)
    specs8 = pipe_length_specs(tmp_path, lengths=[640], seeds=1, f0_factor=8.0)
    extra = {s.key: run_cost_s(t)[1] - run_cost_s(s)[1] for s, t in zip(specs4, specs8)}
    base = max(run_cost_s(s)[1] for s in specs4)
    room = (base + min(extra.values()) + 1.0) / 3600.0  # one worker each: the longest run
    kept, up = upgrade_records(specs4, specs8, room, 2)
    assert up == [min(extra, key=extra.get).rsplit("_seed", 1)[0]]
    assert [s.t_end for s in kept] == [
        (t if s.key == min(extra, key=extra.get) else s).t_end for s, t in zip(specs4, specs8)]
    with pytest.raises(ValueError, match=r"f0_target must be a number >= f0_factor \(4\)"):
        pipe_length_plan(tmp_path, lengths=[80], seeds=1, f0_target=2.0)


def test_plan_bad_input(tmp_path):
    with pytest.raises(ValueError, match="N = 0.375 Lz"):
        pipe_length_specs(tmp_path, lengths=[84], st_values=[10])
    with pytest.raises(ValueError, match="repeat"):
        pipe_length_specs(tmp_path, lengths=[80, 80], st_values=[10])
    with pytest.raises(ValueError, match="seeds"):
        pipe_length_specs(tmp_path, lengths=[80], st_values=[10], seeds=0)
    with pytest.raises(ValueError, match="slab height"):
        pipe_grid(82)


def test_count_bands_on_a_known_kymograph():
    lz = 160
    row = np.full(lz, 0.1)
    for start in (10, 60, 100):  # three bands of 8 a ...
        row[start:start + 8] = 1.0
    row[-3:] = 1.0  # ... and one that wraps round the period (3 + 5 bins)
    row[:5] = 1.0
    row[130] = 1.0  # one dense bin: below 1.5x the mean once smoothed over 4 a, no band
    k = np.tile(row, (4, 1))
    assert count_bands(k) == 4.0
    assert count_bands(np.full((3, lz), 0.3)) == 0.0  # uniform: nothing dense
    with pytest.raises(ValueError, match="n_bins"):
        count_bands(np.ones(5))


def _run(st, lz, seed, log_knee):
    return {"st": st, "lz": lz, "seed": seed, "log10_knee": log_knee, "V_bar": 0.3,
            "V_c": 0.1, "t_record": 4 * lz / 0.1, "spectrum_f": [1.0, 2.0],
            "spectrum_S": [1.0, 0.5]}


def test_summary_verdicts_on_synthetic_knees():
    lengths = [80.0, 160.0, 320.0, 640.0, 1280.0]
    offs = [-0.03, 0.0, 0.03]  # seed scatter: standard error 0.017 dex
    runs = []
    for lz in lengths:
        for seed, o in enumerate(offs):
            runs.append(_run(10.0, lz, seed, math.log10(0.05 / lz) + o))  # moves as 1/Lz
            runs.append(_run(100.0, lz, seed, math.log10(0.05 / min(lz, 320.0)) + o))  # settles
    s = summarize_pipe_length(runs)
    assert s["verdicts"]["10"]["verdict"] == "periodicity"
    assert s["verdicts"]["100"]["verdict"] == "intrinsic"
    assert s["verdicts"]["100"]["settled_log10_f_k"] == pytest.approx(math.log10(0.05 / 320))
    c = [c for c in s["cells"] if c["st"] == 10.0 and c["lz"] == 640.0][0]
    assert c["n_seeds"] == 3 and c["n"] == 240
    assert c["log10_knee"]["err"] == pytest.approx(0.03 / math.sqrt(3))
    assert c["spectrum_S"] == [1.0, 0.5]


def test_a_knee_at_the_return_frequency_is_the_period_when_v_c_falls_with_lz():
    # V_c falls as Lz^-0.5 (St' = 100 coarsens: 0.21 at 80, 0.10 at 640 in the
    # study), and the knee sits at V_c / Lz: it moves as Lz^-1.5, not 1/Lz, yet the
    # period sets it; one seed at 640 is fitted on the 2nd harmonic
    runs = []
    for lz in [80.0, 160.0, 320.0, 640.0]:
        vc = 0.21 * (lz / 80.0) ** -0.5
        for seed, o in enumerate([-0.03, 0.0, 0.03]):
            r = _run(100.0, lz, seed, math.log10(vc / lz) + o)
            r["V_c"] = vc
            r["log10_peak"], r["peak_scaled"] = math.log10(vc / lz) - o, 10 ** -o
            runs.append(r)
    runs[-1]["log10_knee"] = math.log10(2 * runs[-1]["V_c"] / 640.0)
    for lz in [80.0, 160.0, 320.0, 640.0]:  # St' = 10 beside it: a knee that settles
        for seed, o in enumerate([-0.03, 0.0, 0.03]):
            r = _run(10.0, lz, seed, math.log10(0.05 / min(lz, 160.0)) + o)
            # ... while its spectrum peaks at the return frequency, 0.1 / Lz
            r["log10_peak"], r["peak_scaled"] = math.log10(0.1 / lz) + o, 10 ** o
            runs.append(r)
    s = summarize_pipe_length(runs)
    assert s["verdicts"]["10"]["verdict"] == "intrinsic"
    v = s["verdicts"]["100"]
    assert v["verdict"] == "periodicity"
    assert v["all"]["slope"] == pytest.approx(-1.0, abs=0.15)
    assert v["return_time"] == pytest.approx([lz / (0.21 * (lz / 80) ** -0.5)
                                              for lz in (80, 160, 320, 640)])
    # against Lz the same knees fall as Lz^-1.5: neither -1 nor 0
    assert v["against_lz"]["verdict"] == "undecided"
    assert v["against_lz"]["all"]["slope"] == pytest.approx(-1.5, abs=0.2)
    assert v["knee_scaled_by_seed"]["640"] == pytest.approx(
        [10 ** -0.03, 1.0, 2.0], rel=1e-9)
    # the spectrum's maximum: at the return frequency in every seed here
    assert v["peak"]["verdict"] == "periodicity"
    assert v["peak_scaled_by_seed"]["320"] == pytest.approx([10 ** 0.03, 1.0, 10 ** -0.03])
    md = pipe_length_markdown(s)
    assert "f_peak Lz / V_c by seed: Lz = 80: 1.07, 1.00, 0.93" in md
    assert "against Lz: undecided" in md and "Lz = 640: 0.93, 1.00, 2.00" in md
    assert "over Lz / V_c (a/U0) 381-8620 is -1" in md  # 80 / 0.21 to 640 / 0.0742
    assert "The verdicts differ: the period at St' = 100, an intrinsic scale at St' = 10" in md
    assert s["verdicts"]["10"]["peak"]["verdict"] == "periodicity"
    assert ("The spectrum's maximum below f_s, which needs no model, follows the return "
            "frequency V_c / Lz at every St' (periodicity): The low-frequency end follows the "
            "period") in md


def test_the_plugs_passing_rate_tells_a_fixed_spacing_from_the_period():
    # St' = 10: from Lz = 320 on, one plug every 320 a (m* = Lz / 320), so the
    # rate m* V_c / Lz settles at V_c / 320; St' = 100: one pattern per period
    runs = []
    for lz in [80.0, 160.0, 320.0, 640.0, 1280.0]:
        for seed, o in enumerate([-0.02, 0.0, 0.02]):
            for st, m in ((10.0, max(1, int(lz // 320))), (100.0, 1)):
                r = _run(st, lz, seed, math.log10(0.1 / lz))
                r["plug_mode"], r["plug_spacing"] = m, lz / m
                r["log10_comb"] = math.log10(m * 0.1 / lz) + o
                runs.append(r)
    s = summarize_pipe_length(runs)
    v10, v100 = s["verdicts"]["10"], s["verdicts"]["100"]
    assert v10["comb"]["verdict"] == "intrinsic" and v100["comb"]["verdict"] == "periodicity"
    assert v10["mode_by_seed"]["1280"] == [4, 4, 4] and v100["mode_by_seed"]["1280"] == [1, 1, 1]
    c = [c for c in s["cells"] if c["st"] == 10.0 and c["lz"] == 1280.0][0]
    assert c["plug_spacing"]["mean"] == 320.0 and c["plug_mode"]["mean"] == 4.0
    md = pipe_length_markdown(s)
    assert "m* by seed: Lz = 80: 1, 1, 1; Lz = 160: 1, 1, 1; Lz = 320: 1, 1, 1; " \
        "Lz = 640: 2, 2, 2; Lz = 1280: 4, 4, 4." in md
    assert "| 4 ± 0 (320 ± 0) |" in md
    assert "At St' = 10 the plugs' passing rate m* V_c / Lz settles, on average" in md
    assert "At St' = 100 the pipe holds the same number of plugs at every length" in md


def test_knees_on_the_range_edge_do_not_enter_the_verdict():
    # at the three longest lengths every seed's knee is on the lowest allowed point:
    # bounds that move as 1/Lz only because the record does
    runs = []
    for lz in [80.0, 160.0, 320.0, 640.0]:
        for seed, o in enumerate([-0.03, 0.0, 0.03]):
            r = _run(100.0, lz, seed, math.log10(0.05 / lz) + o)
            r["knee_at_edge"] = lz > 80.0
            runs.append(r)
    s = summarize_pipe_length(runs)
    v = s["verdicts"]["100"]
    assert v["verdict"] == "undecided" and v["all"] is None
    assert [c["knee_resolved"] for c in s["cells"]] == [True, False, False, False]
    assert "not resolved" in pipe_length_markdown(s)


def test_whole_command_on_tiny_pipes(tmp_path, capsys):
    from granviz.runs.runner import run_to_file
    from granviz.studies.pipe_length import pipe_length_specs as specs_of

    out = tmp_path / "study"
    out.mkdir()
    specs = specs_of(out, lengths=[40, 48], st_values=[10], seeds=2, t_record=60, t_skip=6,
                     overrides={"hydro": "rpy", "dt": 0.3})
    # an interrupted run: SIGINT at sample 100 (t = 30) stops it with a checkpoint there
    part = specs[-1]

    def interrupt(sim, i):
        if i == 100:
            os.kill(os.getpid(), signal.SIGINT)

    res = run_to_file(part.params, part.t_end, part.path + ".part", grid=part.grid,
                      progress=False, flush_every=3.0, callback=interrupt)
    assert res.interrupted and not res.complete and res.t < part.t_end

    assert cli.main(["study", "pipe-length", "--out", str(out)] + TINY) == 0
    printed = capsys.readouterr().out
    assert "| 10 | 40 | 15 | 2 |" in printed and "## Verdict" in printed
    files = sorted(p for p in os.listdir(out) if p.endswith(".h5"))
    assert files == sorted(os.path.basename(s.path) for s in specs)
    assert not [p for p in os.listdir(out) if p.endswith(".part")]
    summ = json.loads((out / "pipe_length.json").read_text())
    assert summ["schema"] == "granviz.pipe_length" and len(summ["runs"]) == 4
    status = {r["file"]: r["status"] for r in summ["runs"]}
    assert status[os.path.basename(part.path)] == "resumed"
    assert sum(v == "new" for v in status.values()) == 3
    assert set(summ["workers_seen"]) and len(summ["workers_seen"]) <= 2
    for r in summ["runs"]:
        assert r["n_record"] == 200 and math.isfinite(r["V_bar"]) and r["V_bar"] > 0
        assert math.isfinite(r["log10_knee"])
        # the spectrum's maximum lies between f0 and f_s
        f0 = 1.0 / r["t_record"]
        assert f0 * (1 - 1e-9) <= 10 ** r["log10_peak"] <= r["f_s_over_f0"] * f0 * (1 + 1e-9)
        assert r["peak_scaled"] == pytest.approx(10 ** r["log10_peak"] * r["lz"] / r["V_c"])
        assert 1 <= r["plug_mode"] <= r["lz"] / 2
        assert r["plug_spacing"] == pytest.approx(r["lz"] / r["plug_mode"])
        assert r["log10_comb"] == pytest.approx(
            math.log10(r["plug_mode"] * r["V_c"] / r["lz"]))
        assert r["capped_fraction"] == 0.0 and r["collisions_per_sample"] < 50
    for c in summ["cells"]:
        assert c["n_seeds"] == 2 and c["log10_knee"]["err"] is not None
    assert summ["verdicts"]["10"]["verdict"] in ("periodicity", "intrinsic", "undecided")
    for name in ("spectra", "knee", "kymograph"):
        assert (out / f"pipe_length_{name}.png").read_bytes().startswith(PNG_SIGNATURE)
    with RunFile(part.path) as rf:
        assert rf.complete and rf.sampling["n_slabs"] == 12 and rf.sampling["n_bins"] == 48
        resumed = rf.slab_density
    # the resumed run is bitwise the uninterrupted one
    ref = tmp_path / "ref.h5"
    run_to_file(part.params, part.t_end, ref, grid=part.grid, progress=False)
    with RunFile(ref) as rf:
        np.testing.assert_array_equal(rf.slab_density, resumed)

    # a rerun skips every finished file and leaves it untouched
    digests = {p: _digest(out / p) for p in files}
    assert cli.main(["study", "pipe-length", "--out", str(out)] + TINY) == 0
    capsys.readouterr()
    summ2 = json.loads((out / "pipe_length.json").read_text())
    assert all(r["status"] == "skipped" for r in summ2["runs"])
    assert {p: _digest(out / p) for p in files} == digests

    # --report-only analyses the finished files and lists what is missing
    assert cli.main(["study", "pipe-length", "--out", str(out), "--report-only"]
                    + TINY[:1] + ["40", "48", "56"] + TINY[3:]) == 0
    assert "Not run: st10_lz56_seed0, st10_lz56_seed1" in capsys.readouterr().out
    summ3 = json.loads((out / "pipe_length.json").read_text())
    assert len(summ3["runs"]) == 4 and summ3["missing"] == ["st10_lz56_seed0", "st10_lz56_seed1"]
    assert summ3["cells"][0]["log10_knee"] == summ2["cells"][0]["log10_knee"]
    # a budget that now leaves every cell out: their finished runs are still analysed,
    # and the cell without runs is the one listed as left out
    assert cli.main(["study", "pipe-length", "--out", str(out), "--report-only", "--hours",
                     "1e-9"] + TINY[:1] + ["40", "48", "56"] + TINY[3:]) == 0
    capsys.readouterr()
    summ4 = json.loads((out / "pipe_length.json").read_text())
    assert len(summ4["runs"]) == 4 and sorted(summ4["not_run"]) == ["st10_lz56"]
    assert summ4["missing"] == []
    assert summ4["cells"][1]["log10_knee"] == summ2["cells"][1]["log10_knee"]


def test_command_bad_input(tmp_path, capsys):
    assert cli.main(["study", "pipe-length", "--out", str(tmp_path), "--lengths", "84"]
                    + ["--hydro", "rpy", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "N = 0.375 Lz" in err and len(err.strip().splitlines()) == 1
    assert cli.main(["study", "pipe-length", "--out", str(tmp_path), "--dt", "0.3"]) == 2
    assert "--hydro" in capsys.readouterr().err


def test_plan_command_prints_the_runs_and_runs_nothing(tmp_path, capsys):
    out = tmp_path / "plan"
    assert cli.main(["study", "pipe-length", "--out", str(out), "--plan", "--lengths", "80",
                     "1280", "2560", "--st", "100", "--hydro", "rpy"]) == 0
    printed = capsys.readouterr().out
    assert "| 100 | 1280 | 480 |" in printed and "**no**" in printed
    assert "refused by a run: st100_lz2560" in printed
    plan = json.loads((out / "pipe_length_plan.json").read_text())
    assert [r["lz"] for r in plan["rows"]] == [80.0, 1280.0, 2560.0]
    assert (out / "pipe_length_plan.md").read_text().startswith("# Pipe-length study: plan")
    assert not [p for p in os.listdir(out) if ".h5" in p]
    # a run over the budget is refused before anything starts, in one line
    assert cli.main(["study", "pipe-length", "--out", str(out), "--lengths", "2560", "--st",
                     "100", "--hydro", "rpy", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "over the file budget of 1 GB" in err and "st100_lz2560" in err
    assert len(err.strip().splitlines()) == 1
    assert not [p for p in os.listdir(out) if ".h5" in p]


def test_plan_command_states_the_time_budget_and_can_drop_it(tmp_path, capsys):
    out = tmp_path / "plan"
    args = ["study", "pipe-length", "--out", str(out), "--plan", "--lengths", "80", "1280",
            "--st", "100"]
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    # 1 h on 2 workers by default: St' = 100 at 1280 (28 ms a sample, ~4 h a run) is out
    assert "Not run, over the time budget of 1 h on 2 workers" in printed
    assert "St' = 100, Lz = 1280" in printed
    assert json.loads((out / "pipe_length_plan.json").read_text())["over_time"] == ["st100_lz1280"]
    assert cli.main(args + ["--hours", "20"]) == 0
    assert "Not run" not in capsys.readouterr().out
    assert cli.main(args + ["--no-time-budget"]) == 0
    assert "Not run" not in capsys.readouterr().out
    assert json.loads((out / "pipe_length_plan.json").read_text())["over_time"] == []
    # a budget nothing fits is refused before anything runs, in one line
    assert cli.main(["study", "pipe-length", "--out", str(out), "--lengths", "1280", "--st",
                     "100", "--hydro", "rpy", "--hours", "0.01", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no run fits the time budget of 0.01 h" in err and len(err.strip().splitlines()) == 1
    assert not [p for p in os.listdir(out) if ".h5" in p]
