"""granviz run: bad options and bad files are one-line errors (granviz.cli.run)."""

import subprocess
import sys

import h5py
import numpy as np
import pytest

from granviz import cli
from granviz.runs.runner import run_to_file
from sim import SimParams

# The `granviz` console script, run by this interpreter. (``python -m granviz.cli``
# would load cli.py twice, as __main__ and as granviz.cli, with two CommandErrors.)
GRANVIZ = [sys.executable, "-c", "import sys; from granviz.cli import main; sys.exit(main())"]


def _granviz(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv,match", [
    (["--dt", "0.07"], "does not divide"),
    (["--n", "0"], "SimParams.n"),
    (["--st", "-1"], "SimParams.st"),
    (["--rest-overlap=-1e-4"], "SimParams.rest_overlap must lie in [0, 0.01)"),
    (["--rest-overlap", "0.05"], "SimParams.rest_overlap must lie in [0, 0.01)"),
])
def test_bad_run_options_are_one_line_errors(tmp_path, capsys, argv, match):
    code, _, err = _granviz(capsys, "run", "--hydro", "none", "--t-end", "1",
                            "--out", tmp_path / "y.h5", "--no-progress", *argv)
    assert code == 2 and match in err and err.count("\n") == 1
    assert not (tmp_path / "y.h5").exists()


def _bad_file(tmp_path, kind):
    p = tmp_path / f"{kind}.h5"
    if kind == "text":
        p.write_text("not hdf5\n")
    elif kind == "foreign":
        with h5py.File(p, "w") as f:
            f["data"] = np.arange(10)
    elif kind == "truncated":
        good = tmp_path / "good.h5"
        run_to_file(SimParams(n=3, hydro="none"), 0.6, good, progress=False)
        data = good.read_bytes()
        p.write_bytes(data[: len(data) // 2])
    return p


@pytest.mark.parametrize("kind,match", [("missing", "no such file"),
                                        ("truncated", "damaged or truncated"),
                                        ("text", "not an HDF5 file"),
                                        ("foreign", "not a granviz run file")])
def test_bad_files_exit_2_with_one_line(tmp_path, capsys, kind, match):
    p = _bad_file(tmp_path, kind)
    for argv in (["analyze", p], ["run", "--resume", p, "--no-progress"]):
        code, out, err = _granviz(capsys, *argv)
        assert code == 2 and out == ""
        assert err.count("\n") == 1 and match in err and str(p) in err


def test_bad_file_in_a_real_process_has_no_traceback(tmp_path):
    p = _bad_file(tmp_path, "text")
    res = subprocess.run(GRANVIZ + ["analyze", str(p)], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "Traceback" not in res.stderr
    assert res.stderr.startswith("granviz analyze: error:")


def test_contact_must_be_exact_or_paper(tmp_path, capsys):
    # argparse's own choice check, as for --hydro and --restitution
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", "--contact", "soft", "--t-end", "1", "--out", str(tmp_path / "y.h5"),
                  "--no-progress"])
    assert exc.value.code == 2
    assert "--contact: invalid choice: 'soft'" in capsys.readouterr().err
    assert not (tmp_path / "y.h5").exists()


def test_rest_overlap_reaches_the_run_file(tmp_path, capsys):
    from granviz.runs.runfile import RunFile

    out = tmp_path / "r.h5"
    code, _, err = _granviz(capsys, "run", "--hydro", "none", "--n", "12", "--t-end", "3",
                            "--rest-overlap", "2e-4", "--out", out, "--no-progress")
    assert code == 0, err
    with RunFile(out) as rf:
        assert rf.params.rest_overlap == 2e-4
