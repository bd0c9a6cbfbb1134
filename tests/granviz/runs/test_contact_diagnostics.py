"""Contact diagnostics in run files and parameters of files older than the contact fields."""

import h5py

from granviz.runs.runfile import CONTACT_DIAGNOSTICS, RunFile
from granviz.runs.runner import run_to_file
from sim import SimParams, Simulation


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
        for k in ("restitution", "rest_speed"):
            del f["parameters"].attrs[k]
    with RunFile(out) as rf:
        assert rf.contact_diagnostics == {k: 0 for k in CONTACT_DIAGNOSTICS}
        assert rf.params == p.replace(rest_speed=0.0)
