"""Running a study's tasks on Dask distributed: one driver for every study.

:func:`run_tasks` submits one task per run to a Dask cluster (a
LocalCluster of single-threaded worker processes by default, or a running
scheduler), shows a progress bar over the runs, and retries: exceptions
raised by a task are retried by Dask (``retries``), and a task whose worker
was lost more often than the scheduler allows
(:class:`distributed.KilledWorker`) is submitted again under a fresh key,
up to ``retries`` more times. Finished runs live on disk, so a lost result
costs only its analysis. :class:`FileLock` keeps two tasks from writing one
file; :func:`atomic_write` writes a summary so that a reader never sees
half of it.
"""

from __future__ import annotations

import os
import sys
import time as _time

__all__ = ["default_cluster_size", "FileLock", "atomic_write", "run_tasks"]


def default_cluster_size():
    """Workers of the default LocalCluster: one single-threaded process per core."""
    return max(1, os.cpu_count() or 1)


class FileLock:
    """Exclusive ``flock`` on ``path``; the kernel drops it if the holder dies.

    Parameters
    ----------
    path : str
        Lock file (created if missing).
    timeout : float
        Seconds to wait for the lock before :class:`TimeoutError`.
    """

    def __init__(self, path, timeout=600.0):
        self.path, self.timeout, self.fh = path, timeout, None

    def __enter__(self):
        import fcntl
        self.fh = open(self.path, "a")
        t0 = _time.monotonic()
        while True:
            try:
                fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return self
            except BlockingIOError:
                if _time.monotonic() - t0 > self.timeout:
                    self.fh.close()
                    raise TimeoutError(f"{self.path} stayed locked for {self.timeout:g} s")
                _time.sleep(0.2)

    def __exit__(self, *exc):
        import fcntl
        fcntl.flock(self.fh, fcntl.LOCK_UN)
        self.fh.close()
        return False


def atomic_write(path, data, binary=False):
    """Write ``data`` to ``path`` through a temporary file and a rename.

    A reader sees the old file or the whole new one, never a part; when the
    write or the rename fails the temporary file is removed and the error
    raised.
    """
    tmp = os.fspath(path) + ".tmp"
    try:
        with open(tmp, "wb" if binary else "w") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise


def _total_threads(dask_scheduler):
    """Worker threads a scheduler has now (run on it by ``client.run_on_scheduler``)."""
    return sum(ws.nthreads for ws in dask_scheduler.workers.values())


def run_tasks(tasks, *, scheduler=None, n_workers=None, retries=3, progress=True,
              on_submit=None):
    """Run ``tasks`` on Dask and collect their results.

    Parameters
    ----------
    tasks : dict
        ``key -> (fn, args)``: ``fn(*args)`` runs on a worker; keys are
        strings, in submission order.
    scheduler : str, optional
        Address of a running scheduler; default a new LocalCluster.
    n_workers : int, optional
        Size of that LocalCluster (default :func:`default_cluster_size`).
    retries : int
        Retries of a failing task (module docstring).
    progress : bool
        A tqdm bar over the tasks on stderr.
    on_submit : callable, optional
        ``on_submit(client, futures)`` once the first tasks are submitted
        (tests kill a worker from there).

    Tasks go to the scheduler no faster than its workers' threads free up
    (one per thread, the rest as each task ends, in the order of
    ``tasks``). Submitted all at once, runs of distinct keys (each its own
    Dask task group, with no duration known) were all assigned to one of two
    workers, and the other stayed idle for the rest of a study.

    Returns
    -------
    dict
        ``results`` (key -> result), ``failed`` (key -> one-line error),
        ``attempts`` (key -> submissions), ``scheduler`` (address used) and
        ``workers`` (addresses seen).

    Raises
    ------
    ValueError
        ``n_workers`` below 1, or a scheduler that cannot be reached.
    """
    from distributed import Client, KilledWorker, LocalCluster, as_completed
    from tqdm.auto import tqdm

    cluster = None
    if scheduler is None:
        n_workers = default_cluster_size() if n_workers is None else int(n_workers)
        if n_workers < 1:
            raise ValueError(f"n_workers must be >= 1, got {n_workers}")
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        address = cluster.scheduler_address
    else:
        address = str(scheduler)
    results, failed = {}, {}
    attempts = dict.fromkeys(tasks, 0)
    try:
        try:
            client = Client(address, timeout="20s")
        except OSError as exc:
            raise ValueError(f"scheduler {address}: cannot connect ({exc})") from None
        with client:
            def submit(key):
                fn, args = tasks[key]
                attempts[key] += 1
                # a fresh key per attempt: the scheduler forgets an erred key's history
                return client.submit(fn, *args, key=f"{key}-try{attempts[key]}", pure=False,
                                     retries=retries)

            queue = list(tasks)

            if cluster is not None:
                client.wait_for_workers(n_workers, timeout=60)

            def slots():
                # the scheduler's own count (the client's copy of it lags)
                return max(1, client.run_on_scheduler(_total_threads))

            futures = {}
            for k in queue[:slots()]:
                futures[submit(k)] = k
            queue = queue[len(futures):]
            if on_submit is not None:
                on_submit(client, list(futures))
            bar = tqdm(total=len(tasks), unit="run", file=sys.stderr, disable=not progress,
                       dynamic_ncols=True)
            try:
                ac = as_completed(list(futures))
                for fut in ac:
                    key = futures.pop(fut)
                    while queue and len(futures) < slots():
                        nxt = queue.pop(0)
                        new = submit(nxt)
                        futures[new] = nxt
                        ac.add(new)
                    try:
                        results[key] = fut.result()
                        bar.update(1)
                    except Exception as exc:
                        # Dask already retried exceptions (retries=); a worker lost
                        # more often than allowed-failures is worth another go
                        if isinstance(exc, KilledWorker) and attempts[key] <= retries:
                            new = submit(key)
                            futures[new] = key
                            ac.add(new)
                        else:
                            failed[key] = f"{type(exc).__name__}: {exc}"
                            bar.update(1)
            finally:
                bar.close()
            workers = sorted(client.scheduler_info().get("workers", {}))
    finally:
        if cluster is not None:
            cluster.close()
    return {"results": results, "failed": failed, "attempts": attempts, "scheduler": address,
            "workers": workers}
