"""The phase-diagram panel's parts without a server (the click in a browser:
test_browser_phase.py)."""

import math

from app.phase import PHASE_QUANTITIES, PhasePanel, slider_cell


def test_without_a_diagram_the_panel_says_so_in_one_line():
    panel = PhasePanel(None, on_pick=lambda st, n: None)
    assert panel.plot is None
    text = panel.note.object
    assert text.startswith("No phase diagram:") and "\n" not in text
    assert "--phase-diagram" in text


def test_slider_cell_maps_inf_and_refuses_cells_off_the_sliders():
    assert slider_cell(math.inf, 30, (1, 60)) == (math.inf, 30, None)
    assert slider_cell(0.2 + 1e-12, 30, (1, 60))[:2] == (0.2, 30)
    st, n, note = slider_cell(3.0, 30, (1, 60))
    assert st is None and "St' = 3 is not on the St' slider" in note
    st, n, note = slider_cell(10.0, 90, (1, 60))
    assert n is None and "N = 90 is outside the N slider's 1..60" in note
    assert list(PHASE_QUANTITIES.values()) == ["V_c_over_V_bar", "alpha",
                                               "largest_cluster_fraction"]


def test_a_version_1_summary_shows_n_a_for_the_cluster_fraction(tmp_path):
    import json

    from granviz.checks import json_safe
    from granviz.studies.sweep import summarize_sweep

    runs = [{"st": st, "n": 12, "seed": s, "V_c_over_V_bar": 0.3 + 0.1 * s, "alpha": -1.5}
            for st in (10.0, math.inf) for s in (0, 1)]
    old = json_safe(summarize_sweep(runs))
    old["schema_version"] = 1
    for c in old["cells"]:
        del c["largest_cluster_fraction"]
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(old))
    picked = []
    panel = PhasePanel(str(path), on_pick=lambda st, n: picked.append((st, n)))
    plot = panel.plot
    d = plot.source.data
    assert d["st_label"] == ["10", "inf"] and d["n_label"] == ["12", "12"]
    # 0.3, 0.4: mean 0.35, standard error 0.05 (std 0.0707 / sqrt 2)
    assert d["V_c_over_V_bar_text"] == ["0.35 ± 0.05", "0.35 ± 0.05"]
    assert d["largest_cluster_fraction_text"] == ["n/a", "n/a"]
    assert d["text"] == ["0.35\n± 0.05", "0.35\n± 0.05"]
    panel.quantity.value = "largest cluster"
    assert plot.quantity == "largest_cluster_fraction"
    assert plot.source.data["text"] == ["n/a", "n/a"]
    assert (plot.mapper.low, plot.mapper.high) == (0.0, 1.0)
    assert all(math.isnan(v) for v in plot.source.data["value"])
    # a selection reports the cell and is cleared, so the same cell can be clicked again
    plot.source.selected.indices = [1]
    plot.source.selected.indices = [1]
    assert picked == [(math.inf, 12), (math.inf, 12)]
    assert plot.source.selected.indices == []
