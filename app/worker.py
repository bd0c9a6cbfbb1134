"""The simulation thread of one dashboard session.

:class:`SimWorker` owns a :class:`sim.Simulation`, builds it on its own
thread (so a slow start never blocks the web server), steps it, samples it
and publishes into a :class:`app.buffer.SnapshotBuffer`. It never touches
Bokeh or Panel objects.

Loop order, per chunk of samples (the same grid as
:func:`granviz.runs.runner.run_to_file`, so a saved run continues with
``granviz run --resume``)::

    apply queued commands (St', pause, restart, speed limit, save request)
    res = sim.step_sampled(k, sample_every)   # k samples, one compiled call
    samples i+1 .. i+k: z (k, N), V-bar = -<v_z>, collision counts;
    positions and velocities of those with index % position_every == 0
    i += k                                    # sample i is at step i * sample_every
    k = about GRID.chunk_seconds of stepping (1 .. GRID.max_chunk samples; under a
        speed limit at most one publish interval of simulated time)
    every publish_interval seconds of wall time (or after a command):
        hand the raw samples and a new Snapshot to the recorder thread,
        which computes slab densities and kymograph rows (vectorised),
        appends them to the buffer and publishes the snapshot, in order

The chunk is one call that holds the GIL only on the way in and out
(:mod:`sim.stepper`), no Python runs per sample, and the bookkeeping runs
on the recorder thread (at the presentation threads' lower priority): the
simulation thread spends its time stepping. How close the dashboard's
simulation comes to a bare step loop is measured by ``python -m granviz.cli.dashboard_bench``
(figures in the README).

Sample 0 is the initial configuration, as in run files.

Live changes: St' is set on the running simulation between two chunks
(``sim.st = value``). Every other parameter (N, hydro, wall, seed, box,
restitution) restarts the run from a new random configuration: the
dashboard does not add or remove spheres live.

The sampling grid follows the pipe (:func:`grid_for`): slabs of 4 a (the
paper's 20 in 80 a, Lz / 4 in a longer pipe, so f_s = V-bar / 4a keeps its
meaning), kymograph bins of 1 a up to :data:`MAX_KYMO_BINS` bins, and
particle frames every 1.5 a/U0 per 80 a of pipe (a frame's size grows with
N, so the frames of a run take the same memory at every Lz).
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time as _time

import numpy as np

from granviz.runs.sampling import SamplingGrid, frame_rows_of, sample_rows

from .buffer import Snapshot
from .threads import lower_this_thread

__all__ = ["SimWorker", "SaveData", "GRID", "grid_for", "SLAB_HEIGHT", "MAX_KYMO_BINS"]

#: The dashboard's sampling grid in the paper's 80-a cell: the paper's (as
#: ``granviz run``), in compiled stepping calls of about 10 ms (a command
#: waits at most this long) and at most 512 samples.
GRID = SamplingGrid(chunk_seconds=0.01, max_chunk=512)
#: Slab height of the density series, a (Ichiki 1995: 20 slabs in 80 a).
SLAB_HEIGHT = 4.0
#: Most kymograph bins along z: the plot draws z on ~500 px, so finer bins
#: would not show, and the rows stay small (4 a bins at Lz = 1280).
MAX_KYMO_BINS = 320
#: Most publications queued for the recorder before the simulation thread
#: waits for it (2 s of publications at the default interval): a recorder
#: that cannot keep up must not pile up raw samples without bound.
MAX_BACKLOG = 40


def grid_for(lz):
    """The dashboard's sampling grid for a pipe of height ``lz`` (a).

    :data:`GRID` with Lz / :data:`SLAB_HEIGHT` slabs (at least 1),
    min(Lz, :data:`MAX_KYMO_BINS`) kymograph bins and particle frames every
    1.5 a/U0 per 80 a of pipe (module docstring). The 80-a cell gets
    :data:`GRID` itself.
    """
    lz = float(lz)
    per = max(1, round(lz / 80.0))
    return GRID.replace(n_slabs=max(1, round(lz / SLAB_HEIGHT)),
                        n_bins=max(1, min(round(lz), MAX_KYMO_BINS)),
                        position_every=GRID.position_every * per)


class SaveData:
    """Everything needed to write the current run to a run file.

    Attributes
    ----------
    params : sim.SimParams
        Parameters, with ``st`` replaced by the St' in effect now.
    initial_st : float
        St' the run started with.
    state : dict
        ``Simulation.get_state()`` at the last sample.
    samples, frames : dict
        Copies of the history columns (see :class:`app.buffer.History`).
    wall_positions : numpy.ndarray, shape (M, 3)
    sample_every, position_every : int
        Steps per sample and samples per frame.
    grid : granviz.runs.sampling.SamplingGrid
        The run's sampling grid (:func:`grid_for`).
    dt_sample : float
    time : float
        Time of the last sample, a/U0.
    step : int
    """

    def __init__(self, **kw):
        self.__dict__.update(kw)


class _Stop(Exception):
    pass


class _Recorder:
    """Thread that runs the worker's bookkeeping jobs, one at a time, in order.

    The simulation thread hands over raw samples (z rows, V-bar, counts);
    this thread computes their slab-density and kymograph rows and puts
    them into the buffer with the snapshot, and runs the buffer's resets
    between runs, so that the simulation thread spends its time stepping.
    It runs at the presentation threads' lower priority (app.threads).
    """

    def __init__(self, name):
        self._q = queue.Queue()
        self.error = None
        self.thread = threading.Thread(target=self._main, name=name, daemon=True)

    def submit(self, fn, *args):
        self._q.put((fn, args))

    def flush(self):
        """Wait until every job submitted so far has run."""
        self._q.join()

    def backlog(self):
        """Jobs waiting to run (approximate)."""
        return self._q.qsize()

    def close(self, timeout=10.0):
        """Run what is queued, then end the thread and join it."""
        if self.thread.ident is None:
            return True
        self._q.put(None)
        self.thread.join(timeout)
        return not self.thread.is_alive()

    def _main(self):
        lower_this_thread()
        while True:
            job = self._q.get()
            try:
                if job is None:
                    return
                fn, args = job
                try:
                    fn(*args)
                except Exception as exc:  # reported by the simulation thread
                    self.error = exc
            finally:
                self._q.task_done()


class SimWorker:
    """Background thread stepping one simulation and publishing snapshots.

    Parameters
    ----------
    buffer : app.buffer.SnapshotBuffer
        Where snapshots and history rows go.
    params : sim.SimParams
        First run's parameters.
    publish_interval : float
        Wall-clock seconds between publications while running (default
        0.05 s: at least 4 times faster than the dashboard's refresh).
    speed_limit : float or None
        Most simulated time per wall-clock second, (a/U0)/s; None: as fast
        as possible.
    on_exit : callable, optional
        Called (no arguments) by the thread when it ends, whatever the
        reason; the session uses it to free its simulation slot.
    paused : bool
        Start paused (the run is built, sample 0 published, no steps).

    Notes
    -----
    Every public method only queues a command and returns at once (except
    :meth:`request_save`, which waits for the answer, and :meth:`stop`,
    which joins). The thread is a daemon so a stuck simulation can never
    keep the interpreter alive.
    """

    def __init__(self, buffer, params, *, publish_interval=0.05, speed_limit=None,
                 on_exit=None, paused=False, name="granviz-sim",
                 recorder_name="granviz-record"):
        self.buffer = buffer
        self._params = params
        self._publish_interval = float(publish_interval)
        self._speed_limit = speed_limit
        self._on_exit = on_exit
        self._paused = bool(paused)
        self._cmds = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)
        self._recorder = _Recorder(recorder_name)
        self._lz = float(params.box[2])
        self._grid = grid_for(params.box[2])
        self._plan = None
        self._generation = 0
        self._sim = None
        self._status = "starting"
        self._message = ""

    # -- control (any thread) ------------------------------------------------

    def start(self):
        self._recorder.thread.start()
        self._thread.start()
        return self

    @property
    def thread(self):
        """The simulation thread."""
        return self._thread

    @property
    def threads(self):
        """The simulation thread and its recorder thread."""
        return [self._thread, self._recorder.thread]

    def is_alive(self):
        return self._thread.is_alive()

    def set_st(self, st):
        """Apply St' to the running simulation at the next sample boundary."""
        self._cmds.put(("st", float(st)))

    def pause(self):
        self._cmds.put(("pause", None))

    def resume(self):
        self._cmds.put(("resume", None))

    def restart(self, params, paused=None):
        """Start a new run with ``params`` (new random configuration)."""
        self._cmds.put(("restart", (params, paused)))

    def set_speed_limit(self, limit):
        """Most (a/U0) per wall second, or None for no limit."""
        self._cmds.put(("speed", None if limit is None else float(limit)))

    def request_save(self, timeout=30.0):
        """Ask the thread for a consistent copy of the run (blocks).

        Returns
        -------
        SaveData

        Raises
        ------
        RuntimeError
            No simulation is running (error state), or no answer in time.
        """
        if not self._thread.is_alive():
            raise RuntimeError("the simulation thread is not running")
        box = queue.SimpleQueue()
        self._cmds.put(("save", box))
        try:
            ans = box.get(timeout=timeout)
        except queue.Empty:
            raise RuntimeError("the simulation thread did not answer in time") from None
        if isinstance(ans, Exception):
            raise ans
        return ans

    def stop(self, timeout=10.0):
        """Stop the thread and join it (up to ``timeout`` s). Returns True if it ended."""
        self._stop.set()
        self._cmds.put(("stop", None))
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    # -- the thread ------------------------------------------------------------

    def _main(self):
        try:
            self._start_run(self._params)
            self._loop()
        except _Stop:
            pass
        finally:
            self._status = "stopped"
            try:
                self._publish(force_snapshot=True)
            except Exception:  # never let a failing publish hide the exit
                pass
            self._recorder.close()
            if self._on_exit is not None:
                self._on_exit()

    def _start_run(self, params):
        from sim import Simulation

        self._generation += 1
        self._params = params
        self._sim = None
        self._pending = []
        self._rate = collections.deque()
        self._status, self._message = "starting", ""
        self._grid = grid = grid_for(params.box[2])
        self._recorder.submit(self.buffer.reset, self._generation, params.n, grid.n_slabs,
                              grid.n_bins)
        self._publish(force_snapshot=True)
        try:
            plan = grid.plan(params.dt)
            sim = Simulation(params)
        except Exception as exc:  # bad parameters, a placement that cannot be done
            self._status, self._message = "error", f"cannot start: {exc}"
            self._publish(force_snapshot=True)
            return
        if self._stop.is_set():
            raise _Stop
        self._sim = sim
        self._plan = plan
        self._lz = float(params.box[2])
        self._i = 0
        self._chunk = 1
        self._segment_start = 0
        self._st_now = sim.st
        self._take_sample()
        self._status = "paused" if self._paused else "running"
        self._publish(force_snapshot=True)
        self._limit_t0 = (_time.perf_counter(), sim.time)

    def _take_sample(self):
        """Sample the current state (sample ``self._i``): the run's first sample."""
        self._add_samples(self._sim.current_sample(), first=self._i)

    def _add_samples(self, res, first):
        """Queue samples ``first, first + 1, ...`` of a :class:`sim.SampleBatch`."""
        k = len(res)
        if k == 0:
            return
        pos, vel = res.positions, res.velocities
        fr = frame_rows_of(first, k, self._plan)
        # copies, not views: a view keeps the chunk's whole (k, N, 3) position
        # and velocity arrays alive for as long as the job waits for the recorder
        self._pending.append((first, res.step, pos[:, :, 2].copy(), vel[:, :, 2].copy(),
                              res.n_collisions, pos[fr], vel[fr]))

    @staticmethod
    def _rows(pending, plan, lz):
        """History rows of consecutive queued samples (runs on the recorder):
        :func:`granviz.runs.sampling.sample_rows`, as a run file gets them."""
        if not pending:
            return None, None
        first = pending[0][0]
        step, z, vz, nc, pos, vel = (np.concatenate(c) for c in list(zip(*pending))[1:])
        rows = sample_rows(z, vz, step, nc, first, grid_for(lz), plan, lz, pos, vel)
        frames = rows.frame_columns() if len(rows.frame_rows) else None
        return rows.sample_columns(), frames

    def _record(self, pending, plan, lz, snap):
        samples, frames = self._rows(pending, plan, lz)
        self.buffer.publish(snap, samples, frames)

    def _publish(self, force_snapshot=False):
        """Hand the samples so far and a new snapshot to the recorder."""
        pending = self._pending if self._sim is not None else []
        if not pending and not force_snapshot:
            return
        self._pending = []
        sim = self._sim
        now = _time.perf_counter()
        sps, tps = self._step_rate(now)
        p = self._params
        if sim is None:
            snap = Snapshot(generation=self._generation, status=self._status,
                            message=self._message, params=p, st=p.st,
                            box=np.array(p.box, dtype=float), wall_clock=now,
                            dt_sample=GRID.dt_sample)
        else:
            snap = Snapshot(
                generation=self._generation, status=self._status, message=self._message,
                params=p, st=sim.st, time=self._i * self._plan.dt_sample,
                step_count=sim.step_count, n_collisions=int(sim.n_collisions),
                n_event_cap_hits=int(sim.n_event_cap_hits),
                positions=sim.positions, velocities=sim.velocities,
                wall_positions=sim.wall_positions, box=sim.box, steps_per_s=sps,
                time_per_s=tps, n_samples=self._i + 1, segment_start=self._segment_start,
                dt_sample=self._plan.dt_sample, wall_clock=now)
        self._recorder.submit(self._record, pending, self._plan, self._lz, snap)
        # the recorder (at a lower priority) fell behind: wait until it has
        # caught up halfway rather than queue raw samples without bound; a
        # stop ends the wait at once
        if self._recorder.backlog() > MAX_BACKLOG:
            while self._recorder.backlog() > MAX_BACKLOG // 2 and not self._stop.is_set():
                self._stop.wait(0.005)
        self._last_publish = now

    def _step_rate(self, now):
        """Steps and simulated time per second over the last ~2 s of running."""
        r = self._rate
        if self._sim is None or self._status != "running":
            return 0.0, 0.0
        r.append((now, self._sim.step_count))
        while len(r) > 2 and now - r[0][0] > 2.0:
            r.popleft()
        if len(r) < 2 or r[-1][0] - r[0][0] <= 0:
            return 0.0, 0.0
        sps = (r[-1][1] - r[0][1]) / (r[-1][0] - r[0][0])
        return sps, sps * self._params.dt

    def _apply(self, cmd, arg):
        """Run one command; returns True if something changed that should show."""
        if cmd == "stop":
            raise _Stop
        if cmd == "st":
            if self._sim is not None and arg != self._sim.st:
                try:
                    self._sim.params.replace(st=arg)  # validates
                except ValueError as exc:
                    self._message = str(exc)
                    return True
                self._publish()  # rows so far belong to the old St'
                # St' and the segment start change together: no snapshot
                # shows the new St' with the old segment
                self._sim.st = arg
                self._segment_start = self._i
                self._message = ""
            return True
        if cmd == "pause":
            self._paused = True
            if self._status == "running":
                self._status = "paused"
            self._rate.clear()
            return True
        if cmd == "resume":
            self._paused = False
            if self._status == "paused":
                self._status = "running"
                self._limit_t0 = (_time.perf_counter(), self._sim.time)
            return True
        if cmd == "speed":
            self._speed_limit = arg
            if self._sim is not None:
                self._limit_t0 = (_time.perf_counter(), self._sim.time)
            return True
        if cmd == "restart":
            params, paused = arg
            if paused is not None:
                self._paused = bool(paused)
            self._start_run(params)
            return False  # _start_run published
        if cmd == "save":
            arg.put(self._save_data())
            return False
        raise ValueError(f"unknown command {cmd!r}")

    def _save_data(self):
        if self._sim is None:
            return RuntimeError("no simulation to save (" + (self._message or self._status) + ")")
        self._publish()  # all samples into the buffer, so history == state
        self._recorder.flush()
        if self._recorder.error is not None:
            return RuntimeError(f"recording the samples failed: {self._recorder.error!r}")
        sim = self._sim
        samples = self.buffer.samples()
        frames = self.buffer.frames()
        return SaveData(
            params=self._params.replace(st=sim.st), initial_st=self._params.st,
            state=sim.get_state(), samples=samples, frames=frames,
            wall_positions=sim.wall_positions, sample_every=self._plan.sample_every,
            position_every=self._plan.position_every, grid=self._grid,
            dt_sample=self._plan.dt_sample,
            time=self._i * self._plan.dt_sample, step=sim.step_count)

    def _drain(self, block_timeout=None):
        """Apply queued commands; with ``block_timeout`` wait for the first."""
        changed = False
        try:
            if block_timeout is not None:
                cmd, arg = self._cmds.get(timeout=block_timeout)
                changed |= self._apply(cmd, arg)
            while True:
                cmd, arg = self._cmds.get_nowait()
                changed |= self._apply(cmd, arg)
        except queue.Empty:
            pass
        if changed:
            self._publish(force_snapshot=True)

    def _loop(self):
        while not self._stop.is_set():
            if self._sim is None or self._paused:
                self._drain(block_timeout=0.5)
                continue
            self._drain()
            if self._sim is None or self._paused:
                continue
            # a chunk of samples in one compiled call (no Python per sample),
            # about GRID.chunk_seconds long
            k = self._chunk
            t0 = _time.perf_counter()
            try:
                res = self._sim.step_sampled(k, self._plan.sample_every)
            except Exception as exc:  # a failing step must not kill the session
                part = getattr(exc, "samples", None)
                if part is not None:
                    self._add_samples(part, first=self._i + 1)
                    self._i += len(part)
                self._status, self._message = "error", f"simulation failed: {exc!r}"
                self._sim = None
                self._publish(force_snapshot=True)
                continue
            now = _time.perf_counter()
            self._add_samples(res, first=self._i + 1)
            self._i += k
            per = (now - t0) / k
            self._chunk = int(min(GRID.max_chunk, max(1, GRID.chunk_seconds / max(per, 1e-9))))
            if self._speed_limit is not None:
                # under a limit, no chunk runs ahead by more than a publish
                # interval of simulated time (a fast run took 150 a/U0 per
                # chunk and then stood still for seconds)
                most = self._speed_limit * self._publish_interval / self._plan.dt_sample
                self._chunk = int(max(1, min(self._chunk, most)))
            if now - self._last_publish >= self._publish_interval:
                self._publish(force_snapshot=True)
                if self._recorder.error is not None:
                    self._status = "error"
                    self._message = f"recording the samples failed: {self._recorder.error!r}"
                    self._sim = None
                    self._publish(force_snapshot=True)
            if self._speed_limit is not None:
                self._throttle(now)

    def _throttle(self, now):
        t_wall0, t_sim0 = self._limit_t0
        ahead = (self._sim.time - t_sim0) / self._speed_limit - (now - t_wall0)
        if ahead < -0.5:
            # more than 0.5 s behind (a busy machine): do not sprint to
            # catch up, carry on at the limit from here
            self._limit_t0 = (now, self._sim.time)
        elif ahead > 0:
            # wait on the command queue, so a command ends the wait at once
            try:
                cmd, arg = self._cmds.get(timeout=min(ahead, 0.5))
            except queue.Empty:
                return
            if self._apply(cmd, arg):
                self._publish(force_snapshot=True)


def params_summary(params, st=None):
    """One line describing a run: St', N, hydro, wall, seed."""
    st = params.st if st is None else st
    st_txt = "inf" if math.isinf(st) else f"{st:g}"
    return (f"St' = {st_txt}, N = {params.n}, hydro = {params.hydro}, "
            f"wall = {'on' if params.wall else 'off'}, seed = {params.seed}")
