"""Contact diagnostics in run files and parameters of files older than the contact fields."""

import h5py
import numpy as np

from granviz.runs.runfile import CONTACT_DIAGNOSTICS, OVERLAP_DIAGNOSTICS, RunFile
from granviz.runs.runner import run_to_file
from sim import SimParams, Simulation
from sim.overlap import OVERLAP_EDGES


def test_run_file_keeps_the_contact_counts_and_old_files_still_load(tmp_path):
    out = tmp_path / "r.h5"
    p = SimParams(n=45, st=10.0, hydro="rpy", dt=0.3, seed=1, rest_speed=0.01)
    run_to_file(p, 600.0, out, progress=False)
    ref = Simulation(p)
    ref.run(600.0)
    with RunFile(out) as rf:
        c = rf.contact_diagnostics
        assert rf.params == p
    assert set(c) == set(CONTACT_DIAGNOSTICS)
    assert c["n_rest_events"] == ref.n_rest_events > 0
    assert c["rest_energy_removed"] == ref.rest_energy_removed
    assert c["n_event_cap_hits"] == ref.n_event_cap_hits
    # a file written before these existed: no attributes, no parameter fields
    with h5py.File(out, "r+") as f:
        for k in CONTACT_DIAGNOSTICS:
            del f["granviz"].attrs[k]
        for k in ("restitution", "rest_speed", "rest_overlap"):
            del f["parameters"].attrs[k]
    with RunFile(out) as rf:
        assert rf.contact_diagnostics == {k: 0 for k in CONTACT_DIAGNOSTICS}
        # such a file ran without resting and, so, without deferred rests
        assert rf.params == p.replace(rest_speed=0.0, rest_overlap=0.0)


def test_paper_run_records_contact_and_overlaps_and_resumes_bitwise(tmp_path):
    # St' = 10 with the far field only: the paper's stepping lets pairs overlap
    p = SimParams(n=30, st=10.0, hydro="rpy", dt=0.3, seed=2, contact="paper")
    whole, split = tmp_path / "whole.h5", tmp_path / "split.h5"
    run_to_file(p, 300.0, whole, flush_every=30.0, progress=False)
    run_to_file(p, 150.0, split, flush_every=30.0, progress=False)
    res = run_to_file(None, 300.0, split, resume=True, progress=False)  # extends it
    assert res.resumed_from == 150.0 and res.max_overlap > 0.0
    ref = Simulation(p)
    ref.run(300.0)
    with RunFile(whole) as a, RunFile(split) as b:
        assert a.params == b.params == p and a.params.contact == "paper"
        for name in ("positions", "velocities", "n_collisions", "slab_density"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        oa, ob = a.overlap_diagnostics, b.overlap_diagnostics
        assert oa == ob
    assert oa["max"] == ref.max_overlap > 0.0
    assert oa["counts"] == ref.overlap_counts.tolist() and oa["n"] > 0
    assert oa["edges"] == OVERLAP_EDGES.tolist()
    assert oa["median"] == ref.overlap_median > 0.0
    # a file written before the contact field and the overlap attributes
    with h5py.File(whole, "r+") as f:
        del f["parameters"].attrs["contact"]
        for k in OVERLAP_DIAGNOSTICS + ("overlap_edges",):
            del f["granviz"].attrs[k]
    with RunFile(whole) as rf:
        assert rf.params.contact == "exact"
        assert rf.overlap_diagnostics == {"max": 0.0, "median": 0.0, "n": 0, "edges": [],
                                          "counts": []}
