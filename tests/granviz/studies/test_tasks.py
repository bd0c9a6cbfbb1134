"""The Dask driver of the studies: every worker gets work."""

import os
import sys
import time

import cloudpickle

from granviz.studies.tasks import run_tasks

# the workers import granviz, not the tests: ship this module's functions by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _busy(seconds):
    """A task that holds its worker for ``seconds`` and says which process ran it."""
    time.sleep(seconds)
    return os.getpid()


def test_tasks_are_shared_between_the_workers():
    # eight equal tasks on 2 workers: submitted all at once (before), every one of
    # them was assigned to one worker and the other stayed idle
    tasks = {f"run{i}": (_busy, (0.4,)) for i in range(8)}
    out = run_tasks(tasks, n_workers=2, progress=False)
    assert not out["failed"] and sorted(out["results"]) == sorted(tasks)
    pids = list(out["results"].values())
    assert len(set(pids)) == 2 and os.getpid() not in pids
    # one slot per worker, refilled as each task ends: 4 and 4 (3 and 5 at worst,
    # when a task ends as the next is being sent)
    assert min(pids.count(p) for p in set(pids)) >= 3
    assert all(v == 1 for v in out["attempts"].values())


def test_a_worker_that_joins_late_gets_work():
    # the race of a fresh LocalCluster: the scheduler had one worker when the
    # study submitted, and a second joined a moment later
    import threading

    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        threading.Timer(0.5, cluster.scale, (2,)).start()
        tasks = {f"run{i}": (_busy, (0.5,)) for i in range(10)}
        out = run_tasks(tasks, scheduler=cluster.scheduler_address, progress=False)
    pids = list(out["results"].values())
    assert not out["failed"] and len(pids) == 10
    assert len(set(pids)) == 2 and min(pids.count(p) for p in set(pids)) >= 3
