import os

# Keep BLAS single-threaded: the suite runs on 2 shared cores and the
# matrices are small (60 x 60), where threading only adds noise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

#: the session's exit status, kept for :func:`pytest_unconfigure`
_EXIT = {}


def pytest_sessionfinish(session, exitstatus):
    _EXIT["status"] = int(exitstatus)


def pytest_unconfigure(config):
    # Leave without the interpreter's teardown once pytest has reported: in a
    # fresh virtual environment a native library's thread aborted the process
    # at exit after every test had passed ("terminate called without an active
    # exception", exit 134; seen once, in a fresh clone on 2026-12-23), which
    # would turn a passing run into a failing one. The status is pytest's own.
    import sys

    if "status" in _EXIT and os.environ.get("GRANVIZ_TEST_TEARDOWN") != "1":
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT["status"])
