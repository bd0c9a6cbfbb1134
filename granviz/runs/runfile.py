"""HDF5 run files in the H5MD 1.1 layout: :class:`RunWriter` and :class:`RunFile`.

A run file holds one simulation as it goes: particle positions and velocities
every few samples, the slab density series every sample (0.3 a/U0 by
default), the kymograph every sample or every few samples, the mean settling
speed and the collision count, every :class:`sim.SimParams` field, the granviz
version, and the state needed to continue the run bitwise identically
(``/granviz/checkpoint``).

Layout (H5MD 1.1, https://nongnu.org/h5md/h5md.html; ``{step,time,value}``
is an H5MD time-dependent element, ``(T, ...)`` its ``value`` shape)::

    /h5md                      version = [1, 1]
        author                 name
        creator                name = "granviz", version
    /particles/all             the N mobile spheres
        box                    dimension = 3, boundary = periodic x 3
            edges              {step,time,value}  (F, 3)
        position               {step,time,value}  (F, N, 3)
        velocity               {step,time,value}  (F, N, 3)   step/time shared
    /particles/wall            only with a wall: the M fixed spheres
        box                    dimension = 3, boundary, edges (3,)
        position               (M, 3)            time-independent
    /observables               every sample, all sharing one step/time pair
        slab_density           {step,time,value}  (T, n_slabs)  float64, or
                               uint8/16/32 counts (compact_slabs)
        kymograph              {step,time,value}  (T_k, n_bins)
        v_bar                  {step,time,value}  (T,)  mean downward speed, U0
        n_collisions           {step,time,value}  (T,)  cumulative count
    /parameters                attrs: every SimParams field, granviz_version,
                               schema, schema_version, units
        sampling               attrs: dt_sample, sample_every, position_every,
                               kymograph_every, slab_dtype, projected_bytes, ...
    /granviz                   attrs: n_samples, n_frames, t_end, complete; the
                               contact and overlap diagnostics of the last flush
        commit                 (8,) float64: the last completed flush (below)
        checkpoint/0, /1       Simulation.get_state(), two alternating slots

The kymograph keeps the row of every ``kymograph_every``-th stored sample
(stored samples 0, k, 2k, ...; ``T_k = ceil(T / k)``). With k = 1 (the
default, the paper's runs) it shares the step/time pair of the other
observables; with k > 1 it has its own (H5MD allows either). Counts of the
slab series stored as unsigned integers are exact (the count in a slab is
at most N, and the dtype holds N); readers get float64 either way.
``projected_bytes`` is the file size the layout projects for ``t_end``
(:func:`granviz.runs.storage.projected_file_bytes`), ``budget_bytes`` the
budget the intervals were chosen for, if any
(:func:`granviz.runs.storage.plan_storage`).

Units are the model's reduced units (length a, time a/U0, velocity U0), so
datasets carry no H5MD ``unit`` attribute (the attribute is optional in the
H5MD units module and its strings are physical units); they are named in the
``/parameters`` attributes ``length_unit``, ``time_unit``, ``velocity_unit``.
MDAnalysis' H5MD reader therefore needs ``convert_units=False``; see
:func:`mdanalysis_universe`.

Crash safety: rows are buffered in memory and written to HDF5 only in
:meth:`RunWriter.flush`. Between flushes the HDF5 library does not touch the
file, so a process killed at any such moment (SIGKILL included) leaves a
consistent file holding everything up to the last flush. A flush is a small
two-phase commit: (1) the new rows and the checkpoint, into the slot that the
last commit does not name, then an HDF5 flush; (2) one 64-byte write of
``/granviz/commit`` = [sequence, slot, n_samples, n_frames, checkpoint
n_samples, checkpoint n_frames, checkpoint step, checkpoint time] and a
second HDF5 flush. Readers and resume trust only the commit record, so a kill
inside phase (1) leaves the previous flush intact (a checkpoint half
overwritten in place is what broke bitwise resume before this scheme). HDF5
has no journal, so a kill inside the HDF5 flush of phase (1) can in rare
cases still damage the file's own metadata.
"""

from __future__ import annotations

import getpass
import math
import os

import numpy as np

from granviz import __version__
from granviz.runs.storage import (
    CHUNK_BYTES,
    chunk_rows,
    projected_file_bytes,
    slab_dtype_for,
)

SCHEMA = "granviz.run"
SCHEMA_VERSION = 1

#: Fields of ``/granviz/commit``.
_COMMIT = ("sequence", "slot", "n_samples", "n_frames", "ck_n_samples", "ck_n_frames",
           "ck_step", "ck_time")

_UNITS = {"length_unit": "a (sphere radius)", "time_unit": "a/U0",
          "velocity_unit": "U0 (single-sphere settling velocity)"}


class RunFileError(Exception):
    """A run file that cannot be used: missing, not HDF5, damaged or foreign.

    The message is one line naming the file and what is wrong.
    """


# --------------------------------------------------------------------------
# small helpers

def _resizable(group, name, row_shape, dtype, chunk_bytes=CHUNK_BYTES):
    row_shape = tuple(int(s) for s in row_shape)
    return group.create_dataset(
        name, shape=(0,) + row_shape, maxshape=(None,) + row_shape, dtype=dtype,
        chunks=(chunk_rows(row_shape, dtype, chunk_bytes),) + row_shape)


def _append(ds, rows):
    rows = np.asarray(rows, dtype=ds.dtype)
    if rows.shape[0] == 0:
        return
    n = ds.shape[0]
    ds.resize(n + rows.shape[0], axis=0)
    ds[n:] = rows


def _attr_value(v):
    """A SimParams value as an HDF5 attribute (strings as UTF-8, tuples as arrays)."""
    if isinstance(v, (list, tuple)):
        return np.asarray(v, dtype=float)
    if isinstance(v, bool):
        return np.bool_(v)
    return v


def _from_attr(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray):
        return [x.item() for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


#: SimParams fields newer than some run files: missing ones take their defaults
_LATER_FIELDS = ("restitution", "rest_speed", "contact", "rest_overlap")
#: /granviz attributes from Simulation: steps that hit the event cap, kinetic
#: energy removed by resting contacts (per sphere mass, U0^2), contacts that rested
CONTACT_DIAGNOSTICS = ("n_event_cap_hits", "rest_energy_removed", "n_rest_events")
#: /granviz attributes from Simulation: deepest overlap at a step end (a) and
#: the histogram of overlapping pair-steps (``contact="paper"``), on the bins
#: of the attribute ``overlap_edges`` (a; sim.overlap.OVERLAP_EDGES)
OVERLAP_DIAGNOSTICS = ("max_overlap", "overlap_counts")


def _write_state(group, state):
    """Write a (possibly nested) dict of arrays and scalars into ``group``.

    Datasets whose shape and dtype are unchanged are overwritten in place so
    a long run does not leak file space with every checkpoint.
    """
    for key in list(group.keys()):
        if key not in state:
            del group[key]
    for key, value in state.items():
        if isinstance(value, dict):
            if key in group and not hasattr(group[key], "keys"):
                del group[key]
            _write_state(group.require_group(key), value)
            continue
        kind = "none" if value is None else "str" if isinstance(value, str) \
            else "bool" if isinstance(value, (bool, np.bool_)) \
            else "array" if isinstance(value, np.ndarray) else "scalar"
        if kind == "none":
            arr = np.zeros(0, dtype=np.int8)
        elif kind == "str":
            arr = np.frombuffer(value.encode(), dtype=np.uint8)
        elif kind == "bool":
            arr = np.asarray(value, dtype=np.int8)
        else:
            arr = np.asarray(value)
            if arr.dtype.kind not in "biufc":
                raise ValueError(f"checkpoint state[{key!r}] has unsupported dtype {arr.dtype}")
        old = group.get(key)
        if (old is not None and hasattr(old, "shape") and old.shape == arr.shape
                and old.dtype == arr.dtype):
            if arr.size:
                old[...] = arr
            ds = old
        else:
            if old is not None:
                del group[key]
            ds = group.create_dataset(key, data=arr)
        ds.attrs["kind"] = kind


def _read_state(group):
    out = {}
    for key, obj in group.items():
        if hasattr(obj, "keys"):
            out[key] = _read_state(obj)
            continue
        kind = _from_attr(obj.attrs.get("kind", "array"))
        data = obj[()]
        if kind == "none":
            out[key] = None
        elif kind == "str":
            out[key] = np.asarray(data, dtype=np.uint8).tobytes().decode()
        elif kind == "bool":
            out[key] = bool(data)
        elif kind == "scalar":
            out[key] = np.asarray(data).item()
        else:
            out[key] = np.asarray(data)
    return out


def _read_commit(h5):
    """The ``/granviz/commit`` record as a dict (ints, and ck_time a float)."""
    raw = h5["granviz/commit"][()]
    if raw.shape != (len(_COMMIT),):
        raise RunFileError(f"{h5.filename}: /granviz/commit has shape {raw.shape}")
    out = {k: int(v) for k, v in zip(_COMMIT[:-1], raw[:-1])}
    out["ck_time"] = float(raw[-1])
    return out


def _h5py():
    import h5py
    return h5py


# --------------------------------------------------------------------------
# writer

class RunWriter:
    """Write a run file as a simulation goes (H5MD 1.1 layout, module docstring).

    Rows given to :meth:`add_sample` and :meth:`add_frame` are buffered and
    written in one go, chunked, by :meth:`flush`, together with the
    checkpoint state; only then are they on disk. Use :meth:`create` for a
    new file and :meth:`append` to continue one; both return a context
    manager that closes the file (without marking it complete) on exit.

    Parameters
    ----------
    h5 : h5py.File
        Open file; use :meth:`create` or :meth:`append` instead.
    """

    def __init__(self, h5):
        self._f = h5
        self.path = h5.filename
        part = h5["particles/all"]
        obs = h5["observables"]
        self._pos = part["position/value"]
        self._vel = part["velocity/value"]
        self._frame_step = part["position/step"]
        self._frame_time = part["position/time"]
        self._edges = part["box/edges/value"]
        self._box = np.asarray(h5["parameters"].attrs["box"], dtype=float)
        self._slab = obs["slab_density/value"]
        self._kymo = obs["kymograph/value"]
        self._vbar = obs["v_bar/value"]
        self._ncoll = obs["n_collisions/value"]
        self._sample_step = obs["slab_density/step"]
        self._sample_time = obs["slab_density/time"]
        self.kymograph_every = int(h5["parameters/sampling"].attrs.get("kymograph_every", 1))
        # own step/time only when the kymograph skips samples
        self._kymo_step = obs["kymograph/step"] if self.kymograph_every > 1 else None
        self._kymo_time = obs["kymograph/time"] if self.kymograph_every > 1 else None
        self._commit = _read_commit(h5)
        self.n_samples = self._commit["n_samples"]
        self.n_frames = self._commit["n_frames"]
        self._clear_buffers()

    def _clear_buffers(self):
        self._bs = {"step": [], "time": [], "slab": [], "kymo": [], "kstep": [], "ktime": [],
                    "vbar": [], "ncoll": []}
        self._bf = {"step": [], "time": [], "pos": [], "vel": []}

    # ---- construction

    @classmethod
    def create(cls, path, params, *, grid=None, sample_every=None, dt_sample=None,
               position_every=None, n_slabs=None, n_bins=None, slab_rule=None,
               kymograph_rule=None, wall_positions=None, t_end=None, force=False,
               author=None, chunk_bytes=CHUNK_BYTES, kymograph_every=None):
        """Create a new run file with empty, resizable datasets.

        Parameters
        ----------
        path : str or os.PathLike
            Output file. An existing file is a :class:`RunFileError` unless
            ``force`` is true.
        params : sim.SimParams
            Stored, every field, as attributes of ``/parameters``.
        grid : granviz.runs.sampling.SamplingGrid, optional
            The sampling grid (default ``SamplingGrid()``); it gives every
            value below that is not passed (``sample_every`` and
            ``position_every`` through ``grid.plan(params.dt)``).
        sample_every : int
            Simulation steps between samples (>= 1).
        dt_sample : float
            Time between samples, a/U0 (= sample_every * params.dt).
        position_every : int
            Samples between stored particle frames (>= 1).
        kymograph_every : int
            Stored samples between kymograph rows (>= 1).
        n_slabs, n_bins : int
            Columns of the slab density series and of the kymograph.
        slab_rule, kymograph_rule : str
            Density rules used ("count" or "volume"), stored as attributes.
        wall_positions : (M, 3) array, optional
            Fixed wall spheres, stored in ``/particles/wall`` when M > 0.
        t_end : float, optional
            Intended end time, a/U0 (used by resume).
        force : bool
            Overwrite an existing file.
        author : str, optional
            ``/h5md/author`` name; default the login name.
        chunk_bytes : int
            Target HDF5 chunk size in bytes.
        """
        from granviz.runs.sampling import SamplingGrid

        grid = SamplingGrid() if grid is None else grid
        if sample_every is None or position_every is None or kymograph_every is None:
            plan = grid.plan(params.dt)
            sample_every = plan.sample_every if sample_every is None else sample_every
            position_every = plan.position_every if position_every is None else position_every
            kymograph_every = plan.kymograph_every if kymograph_every is None \
                else kymograph_every
        dt_sample = grid.dt_sample if dt_sample is None else dt_sample
        n_slabs = grid.n_slabs if n_slabs is None else n_slabs
        n_bins = grid.n_bins if n_bins is None else n_bins
        slab_rule = grid.slab_rule if slab_rule is None else slab_rule
        kymograph_rule = grid.kymograph_rule if kymograph_rule is None else kymograph_rule
        h5py = _h5py()
        path = os.fspath(path)
        if os.path.exists(path) and not force:
            raise RunFileError(f"{path} exists; pass --force (force=True) to overwrite it")
        if int(sample_every) < 1:
            raise ValueError(f"sample_every must be >= 1, got {sample_every!r}")
        if int(position_every) < 1:
            raise ValueError(f"position_every must be >= 1, got {position_every!r}")
        if int(kymograph_every) < 1:
            raise ValueError(f"kymograph_every must be >= 1, got {kymograph_every!r}")
        kymograph_every = int(kymograph_every)
        n = int(params.n)
        slab_dtype = slab_dtype_for(n, grid.compact_slabs)
        if slab_dtype.kind == "u" and slab_rule != "count":
            raise ValueError(f"integer slab storage needs slab_rule 'count', got {slab_rule!r}")
        try:
            f = h5py.File(path, "w")
        except OSError as exc:
            raise RunFileError(f"cannot create {path}: {exc}") from None
        try:
            h = f.create_group("h5md")
            h.attrs["version"] = np.array([1, 1], dtype=np.int32)
            if author is None:
                try:
                    author = getpass.getuser()
                except Exception:  # no login name (containers): not an error
                    author = "unknown"
            h.create_group("author").attrs["name"] = str(author)
            c = h.create_group("creator")
            c.attrs["name"] = "granviz"
            c.attrs["version"] = __version__

            box = np.asarray(params.box, dtype=float)
            part = f.create_group("particles/all")
            bx = part.create_group("box")
            bx.attrs["dimension"] = np.int32(3)
            bx.attrs["boundary"] = np.array([b"periodic"] * 3)
            pos = part.create_group("position")
            step = _resizable(pos, "step", (), np.int64, chunk_bytes)
            time = _resizable(pos, "time", (), np.float64, chunk_bytes)
            _resizable(pos, "value", (n, 3), np.float64, chunk_bytes)
            vel = part.create_group("velocity")
            vel["step"], vel["time"] = step, time
            _resizable(vel, "value", (n, 3), np.float64, chunk_bytes)
            # Time-dependent edges: MDAnalysis reads box/edges/value[frame].
            edges = bx.create_group("edges")
            edges["step"], edges["time"] = step, time
            _resizable(edges, "value", (3,), np.float64, chunk_bytes)

            wall = np.zeros((0, 3)) if wall_positions is None else \
                np.asarray(wall_positions, dtype=float).reshape(-1, 3)
            if wall.shape[0] > 0:
                w = f.create_group("particles/wall")
                wb = w.create_group("box")
                wb.attrs["dimension"] = np.int32(3)
                wb.attrs["boundary"] = np.array([b"periodic"] * 3)
                wb.create_dataset("edges", data=box)
                w.create_dataset("position", data=wall)

            obs = f.create_group("observables")
            s = obs.create_group("slab_density")
            sstep = _resizable(s, "step", (), np.int64, chunk_bytes)
            stime = _resizable(s, "time", (), np.float64, chunk_bytes)
            _resizable(s, "value", (int(n_slabs),), slab_dtype, chunk_bytes)
            s.attrs.update({"rule": slab_rule, "n_slabs": int(n_slabs),
                            "slab_height": float(box[2]) / int(n_slabs)})
            k = obs.create_group("kymograph")
            if kymograph_every > 1:
                _resizable(k, "step", (), np.int64, chunk_bytes)
                _resizable(k, "time", (), np.float64, chunk_bytes)
            _resizable(k, "value", (int(n_bins),), np.float64, chunk_bytes)
            k.attrs.update({"rule": kymograph_rule, "n_bins": int(n_bins),
                            "bin_height": float(box[2]) / int(n_bins)})
            if kymograph_every > 1:
                k.attrs["every"] = np.int64(kymograph_every)
            vb = obs.create_group("v_bar")
            _resizable(vb, "value", (), np.float64, chunk_bytes)
            vb.attrs["description"] = "mean downward particle speed -<v_z>, U0"
            nc = obs.create_group("n_collisions")
            _resizable(nc, "value", (), np.int64, chunk_bytes)
            nc.attrs["description"] = "collisions since t = 0 (cumulative)"
            for g in (k, vb, nc) if kymograph_every == 1 else (vb, nc):
                g["step"], g["time"] = sstep, stime

            p = f.create_group("parameters")
            for key, value in params.to_dict().items():
                p.attrs[key] = _attr_value(value)
            p.attrs["granviz_version"] = __version__
            p.attrs["schema"] = SCHEMA
            p.attrs["schema_version"] = np.int32(SCHEMA_VERSION)
            p.attrs.update(_UNITS)
            sm = p.create_group("sampling")
            sm.attrs.update({
                "dt_sample": float(dt_sample), "sample_every": int(sample_every),
                "position_every": int(position_every), "n_slabs": int(n_slabs),
                "n_bins": int(n_bins), "slab_rule": slab_rule,
                "kymograph_rule": kymograph_rule, "kymograph_every": kymograph_every,
                "slab_dtype": slab_dtype.name})
            if grid.budget_bytes is not None:
                sm.attrs["budget_bytes"] = float(grid.budget_bytes)
            if t_end is not None and math.isfinite(t_end):
                from granviz.runs.sampling import n_samples_for
                sm.attrs["projected_bytes"] = np.int64(projected_file_bytes(
                    n=n, n_slabs=int(n_slabs), n_bins=int(n_bins),
                    n_samples=n_samples_for(t_end, float(dt_sample)) + 1,
                    kymograph_every=kymograph_every, position_every=int(position_every),
                    slab_dtype=slab_dtype, n_wall=wall.shape[0],
                    chunk_bytes=chunk_bytes)["total"])

            g = f.create_group("granviz")
            g.attrs.update({"n_samples": 0, "n_frames": 0, "complete": False,
                            "t_end": math.nan if t_end is None else float(t_end)})
            g.create_group("checkpoint")
            # contiguous and written now, so later commits rewrite 64 bytes in place
            g.create_dataset("commit", data=np.array([0, -1, 0, 0, 0, 0, -1, np.nan]))
            f.flush()
        except BaseException:
            f.close()
            raise
        return cls(f)

    @classmethod
    def append(cls, path):
        """Open an existing run file to continue it from its checkpoint.

        Rows past the checkpoint's counts (a kill inside a flush) are dropped.

        Returns
        -------
        writer : RunWriter
        checkpoint : dict
            The stored ``Simulation.get_state()``.
        """
        with RunFile(path) as rf:
            ck = rf.checkpoint
            if ck is None:
                raise RunFileError(f"{rf.path} has no checkpoint to resume from")
            c = _read_commit(rf.h5)
            counts = c["ck_n_samples"], c["ck_n_frames"]
        h5py = _h5py()
        try:
            f = h5py.File(os.fspath(path), "r+")
        except OSError as exc:
            raise RunFileError(f"cannot open {path} for writing: {exc}") from None
        ns, nf = counts
        for name in ("particles/all/position/step", "particles/all/position/time",
                     "particles/all/position/value", "particles/all/velocity/value",
                     "particles/all/box/edges/value"):
            f[name].resize(nf, axis=0)
        for name in ("slab_density/step", "slab_density/time", "slab_density/value",
                     "kymograph/value", "v_bar/value", "n_collisions/value"):
            f["observables/" + name].resize(ns, axis=0)
        k = int(f["parameters/sampling"].attrs.get("kymograph_every", 1))
        if k > 1:  # rows of stored samples 0, k, 2k, ... below ns
            nk = -(-ns // k)
            for name in ("kymograph/step", "kymograph/time", "kymograph/value"):
                f["observables/" + name].resize(nk, axis=0)
        f["granviz"].attrs.update({"n_samples": ns, "n_frames": nf, "complete": False})
        f.flush()
        w = cls(f)
        w.n_samples, w.n_frames = ns, nf
        w._write_commit()
        return w, ck

    # ---- rows

    def add_sample(self, step, time, slab_density, kymograph, v_bar, n_collisions):
        """Buffer one sample of the observables.

        Parameters
        ----------
        step : int
            Simulation step of the sample.
        time : float
            Sample time, a/U0.
        slab_density : (n_slabs,) array
        kymograph : (n_bins,) array or None
            Needed for the stored samples 0, k, 2k, ... (k =
            ``kymograph_every``); ignored (may be None) for the others.
        v_bar : float
            Mean downward speed -<v_z>, U0.
        n_collisions : int
            Collisions since t = 0.
        """
        b = self._bs
        slab = np.asarray(slab_density, dtype=float).reshape(self._slab.shape[1:])
        if self._slab.dtype.kind == "u":
            top = np.iinfo(self._slab.dtype).max
            if not (np.all(slab >= 0) and np.all(slab <= top)
                    and np.array_equal(np.floor(slab), slab)):
                raise ValueError(f"sample {self.n_samples}: slab densities are not whole "
                                 f"counts in the range of {self._slab.dtype} (compact "
                                 "storage needs the count rule)")
            slab = slab.astype(self._slab.dtype)
        on_grid = self.n_samples % self.kymograph_every == 0
        if on_grid and kymograph is None:
            raise ValueError(f"sample {self.n_samples} needs a kymograph row "
                             f"(one every {self.kymograph_every} samples)")
        if on_grid:
            b["kymo"].append(np.asarray(kymograph, dtype=float).reshape(self._kymo.shape[1:]))
            b["kstep"].append(int(step))
            b["ktime"].append(float(time))
        b["step"].append(int(step))
        b["time"].append(float(time))
        b["slab"].append(slab)
        b["vbar"].append(float(v_bar))
        b["ncoll"].append(int(n_collisions))
        self.n_samples += 1

    def add_rows(self, rows):
        """Buffer the samples and frames of a :class:`granviz.runs.sampling.SampleRows`."""
        kymo = dict(zip(rows.kymo_rows.tolist(), rows.kymo))
        for j in range(len(rows)):
            self.add_sample(rows.step[j], rows.time[j], rows.slab[j], kymo.get(j),
                            rows.v_bar[j], rows.n_collisions[j])
        for f, j in enumerate(rows.frame_rows):
            self.add_frame(rows.step[j], rows.time[j], rows.positions[f], rows.velocities[f])

    def add_frame(self, step, time, positions, velocities):
        """Buffer one particle frame: positions and velocities, each (N, 3)."""
        b = self._bf
        b["step"].append(int(step))
        b["time"].append(float(time))
        b["pos"].append(np.array(positions, dtype=float).reshape(self._pos.shape[1:]))
        b["vel"].append(np.array(velocities, dtype=float).reshape(self._vel.shape[1:]))
        self.n_frames += 1

    @property
    def pending(self):
        """Number of buffered (not yet written) sample rows."""
        return len(self._bs["step"])

    def flush(self, state=None, *, time=None, step=None):
        """Write the buffered rows and ``state`` as the checkpoint; commit.

        Two phases (module docstring): rows and checkpoint into the slot the
        last commit does not name, HDF5 flush; then the commit record, HDF5
        flush. Without ``state`` the previous checkpoint stays the one to
        resume from, and rows after it are dropped on resume.

        Parameters
        ----------
        state : dict, optional
            ``Simulation.get_state()`` at the last buffered sample; stored in
            ``/granviz/checkpoint/<slot>`` with the row counts it belongs to.
        time : float, optional
            Simulated time of ``state``, a/U0.
        step : int, optional
            Step count of ``state``.
        """
        b, fb = self._bs, self._bf
        if b["step"]:
            _append(self._sample_step, b["step"])
            _append(self._sample_time, b["time"])
            _append(self._slab, np.stack(b["slab"]))
            if b["kymo"]:
                _append(self._kymo, np.stack(b["kymo"]))
                if self._kymo_step is not None:
                    _append(self._kymo_step, b["kstep"])
                    _append(self._kymo_time, b["ktime"])
            _append(self._vbar, b["vbar"])
            _append(self._ncoll, b["ncoll"])
        if fb["step"]:
            _append(self._frame_step, fb["step"])
            _append(self._frame_time, fb["time"])
            _append(self._pos, np.stack(fb["pos"]))
            _append(self._vel, np.stack(fb["vel"]))
            _append(self._edges, np.broadcast_to(self._box, (len(fb["step"]), 3)))
        self._clear_buffers()
        g = self._f["granviz"]
        g.attrs["n_samples"] = self.n_samples
        g.attrs["n_frames"] = self.n_frames
        c = self._commit
        if state is not None:
            for key in CONTACT_DIAGNOSTICS + OVERLAP_DIAGNOSTICS:  # also readable
                if key in state:                                   # without the checkpoint
                    g.attrs[key] = state[key]
            if "overlap_counts" in state and "overlap_edges" not in g.attrs:
                from sim.overlap import OVERLAP_EDGES
                g.attrs["overlap_edges"] = OVERLAP_EDGES
            slot = 1 if c["slot"] == 0 else 0
            _write_state(g["checkpoint"].require_group(str(slot)), state)
            c.update({"slot": slot, "ck_n_samples": self.n_samples,
                      "ck_n_frames": self.n_frames, "ck_step": -1 if step is None else int(step),
                      "ck_time": math.nan if time is None else float(time)})
        self._f.flush()  # phase 1: rows and checkpoint on disk before the commit names them
        self._write_commit()

    def _write_commit(self):
        c = self._commit
        c.update({"sequence": c["sequence"] + 1, "n_samples": self.n_samples,
                  "n_frames": self.n_frames})
        self._f["granviz/commit"][...] = np.array([c[k] for k in _COMMIT], dtype=float)
        self._f.flush()  # phase 2

    @property
    def t_end(self):
        """Intended end time recorded in the file, a/U0 (NaN if none)."""
        return float(self._f["granviz"].attrs["t_end"])

    def set_t_end(self, t_end):
        """Record the intended end time (a/U0); written at the next flush."""
        self._f["granviz"].attrs["t_end"] = float(t_end)

    def close(self, complete=False):
        """Flush what is buffered (no new checkpoint) and close the file.

        ``complete=True`` marks the run as finished (``/granviz`` attribute).
        """
        if self._f is None:
            return
        try:
            if self.pending or self._bf["step"]:
                self.flush()
            if complete:
                self._f["granviz"].attrs["complete"] = True
                self._f.flush()
        finally:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# --------------------------------------------------------------------------
# reader

class RunFile:
    """Read a run file written by :class:`RunWriter`.

    Arrays are read on access and hold only the rows covered by the last
    flush. Any problem with the file (missing, not HDF5, truncated, not a
    granviz run file, newer schema) is a :class:`RunFileError` with a
    one-line message.

    Parameters
    ----------
    path : str or os.PathLike
    locking : bool, optional
        HDF5 file locking (h5py's ``locking``). ``False`` reads a file that a
        running writer holds open (HDF5 without SWMR): what is read is right
        as long as the writer does not flush meanwhile; if it does, a read
        may raise :class:`RunFileError`, and trying again is the remedy.
    """

    def __init__(self, path, *, locking=None):
        self.path = os.fspath(path)
        h5py = _h5py()
        if not os.path.exists(self.path):
            raise RunFileError(f"{self.path}: no such file")
        if os.path.isdir(self.path):
            raise RunFileError(f"{self.path} is a directory, not a run file")
        try:
            is_h5 = h5py.is_hdf5(self.path)
        except OSError as exc:
            raise RunFileError(f"{self.path}: cannot read ({exc})") from None
        if not is_h5:
            raise RunFileError(f"{self.path} is not an HDF5 file")
        try:
            self._f = h5py.File(self.path, "r", **({} if locking is None else
                                                   {"locking": locking}))
        except OSError as exc:
            msg = str(exc).split(";")[0].strip() or type(exc).__name__
            if "unable to lock file" in msg:
                raise RunFileError(
                    f"{self.path} is open for writing by another process (HDF5 file lock); "
                    "wait for it to finish, or read it with locking=False") from None
            raise RunFileError(
                f"{self.path} is a damaged or truncated HDF5 file ({msg})") from None
        try:
            self._check()
        except RunFileError:
            self._f.close()
            raise
        except Exception as exc:
            self._f.close()
            raise RunFileError(f"{self.path} is damaged ({type(exc).__name__}: {exc})") from None

    def _check(self):
        f = self._f
        p = f.get("parameters")
        schema = None if p is None else _from_attr(p.attrs.get("schema"))
        if schema != SCHEMA:
            raise RunFileError(
                f"{self.path} is an HDF5 file but not a granviz run file "
                f"(no /parameters schema = {SCHEMA!r})")
        ver = int(p.attrs.get("schema_version", -1))
        if ver > SCHEMA_VERSION:
            raise RunFileError(
                f"{self.path} uses run-file schema {ver}, newer than this granviz "
                f"({__version__}) reads ({SCHEMA_VERSION}); upgrade granviz")
        if ver < 1:
            raise RunFileError(f"{self.path} has an invalid schema_version {ver}")
        for name in ("h5md", "particles/all/position/value", "observables/slab_density/value",
                     "observables/kymograph/value", "granviz/commit"):
            if name not in f:
                raise RunFileError(f"{self.path} is an incomplete run file (no /{name})")
        self.params  # validates the stored parameters
        self._read_array("observables/slab_density/value", 0)

    def _read_array(self, name, n):
        try:
            return self._f[name][:n]
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise RunFileError(f"{self.path}: cannot read /{name} ({exc})") from None

    # ---- metadata

    @property
    def params(self):
        """The run's :class:`sim.SimParams`."""
        from sim import SimParams
        from dataclasses import fields
        attrs = self._f["parameters"].attrs
        d = {}
        for fl in fields(SimParams):
            if fl.name not in attrs and fl.name in _LATER_FIELDS:
                continue  # a file written before the field existed: its default
            if fl.name not in attrs:
                raise RunFileError(f"{self.path}: /parameters lacks SimParams field {fl.name!r}")
            d[fl.name] = _from_attr(attrs[fl.name])
        try:
            return SimParams.from_dict(d)
        except ValueError as exc:
            raise RunFileError(f"{self.path}: stored parameters are invalid ({exc})") from None

    @property
    def granviz_version(self):
        """Version of granviz that created the file."""
        return _from_attr(self._f["parameters"].attrs["granviz_version"])

    @property
    def schema_version(self):
        return int(self._f["parameters"].attrs["schema_version"])

    @property
    def sampling(self):
        """Dict of the sampling settings (dt_sample, sample_every, position_every, ...)."""
        return {k: _from_attr(v) for k, v in self._f["parameters/sampling"].attrs.items()}

    @property
    def dt_sample(self):
        """Time between samples of the observables, a/U0."""
        return float(self._f["parameters/sampling"].attrs["dt_sample"])

    @property
    def box(self):
        """(3,) cell sides (Lx, Ly, Lz), units of a."""
        return np.asarray(self._f["parameters"].attrs["box"], dtype=float)

    @property
    def complete(self):
        """True when the run reached its end time and was closed normally."""
        return bool(self._f["granviz"].attrs["complete"])

    @property
    def t_end(self):
        """Intended end time, a/U0 (NaN if not recorded)."""
        return float(self._f["granviz"].attrs["t_end"])

    def _counts(self):
        c = _read_commit(self._f)
        ns, nf = c["n_samples"], c["n_frames"]
        ns = min(ns, self._f["observables/slab_density/value"].shape[0])
        nf = min(nf, self._f["particles/all/position/value"].shape[0])
        return ns, nf

    @property
    def kymograph_every(self):
        """Stored samples between kymograph rows (1: a row at every sample)."""
        return int(self._f["parameters/sampling"].attrs.get("kymograph_every", 1))

    @property
    def kymograph_dt(self):
        """Time between kymograph rows, a/U0 (``kymograph_every * dt_sample``)."""
        return self.kymograph_every * self.dt_sample

    @property
    def n_kymograph_rows(self):
        """Number of stored kymograph rows: those of samples 0, k, 2k, ... stored."""
        k = self.kymograph_every
        return min(-(-self.n_samples // k), self._f["observables/kymograph/value"].shape[0])

    def kymograph_slice(self, start, stop):
        """The slice of kymograph rows whose samples lie in ``start .. stop - 1``.

        ``start`` and ``stop`` are stored-sample indices (negative counts from
        the end, as in Python); the rows are those of samples ``j * k`` in the
        range (k = :attr:`kymograph_every`).
        """
        start, stop, _ = slice(start, stop).indices(self.n_samples)
        k = self.kymograph_every
        return slice(-(-start // k), max(-(-start // k), -(-stop // k)))

    @property
    def n_samples(self):
        """Number of stored samples of the observables."""
        return self._counts()[0]

    @property
    def n_frames(self):
        """Number of stored particle frames."""
        return self._counts()[1]

    # ---- arrays

    def _obs(self, name):
        return self._read_array(f"observables/{name}", self.n_samples)

    @property
    def sample_steps(self):
        """(n_samples,) simulation step of each sample."""
        return self._obs("slab_density/step")

    @property
    def sample_times(self):
        """(n_samples,) time of each sample, a/U0 (exact multiples of dt_sample)."""
        return self._obs("slab_density/time")

    @property
    def slab_density(self):
        """(n_samples, n_slabs) float64 slab density series (rule in ``sampling``;
        integer counts when stored compact, exactly)."""
        return self.read_slab_density()

    def read_slab_density(self, start=None, stop=None, raw=False):
        """Rows ``start:stop`` of the slab series (bounded by the committed rows).

        float64, or with ``raw`` the stored dtype (integer counts of a compact
        file: a quarter or an eighth of the memory).
        """
        rows = slice(start, stop).indices(self.n_samples)
        try:
            x = self._f["observables/slab_density/value"][rows[0]:max(rows[0], rows[1])]
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise RunFileError(f"{self.path}: cannot read /observables/slab_density/value "
                               f"({exc})") from None
        return x if raw or x.dtype == np.float64 else x.astype(np.float64)

    @property
    def kymograph(self):
        """(n_kymograph_rows, n_bins) density along z against time (rule in
        ``sampling``): rows of the samples 0, k, 2k, ... (k = :attr:`kymograph_every`;
        with k = 1 one row per sample)."""
        return self._read_array("observables/kymograph/value", self.n_kymograph_rows)

    @property
    def kymograph_times(self):
        """(n_kymograph_rows,) time of each kymograph row, a/U0."""
        return self._read_array("observables/kymograph/time", self.n_kymograph_rows)

    @property
    def kymograph_steps(self):
        """(n_kymograph_rows,) simulation step of each kymograph row."""
        return self._read_array("observables/kymograph/step", self.n_kymograph_rows)

    @property
    def v_bar(self):
        """(n_samples,) mean downward particle speed -<v_z>, U0."""
        return self._obs("v_bar/value")

    @property
    def n_collisions(self):
        """(n_samples,) collisions since t = 0."""
        return self._obs("n_collisions/value")

    def _part(self, name):
        return self._read_array(f"particles/all/{name}", self.n_frames)

    @property
    def frame_steps(self):
        """(n_frames,) simulation step of each particle frame."""
        return self._part("position/step")

    @property
    def frame_times(self):
        """(n_frames,) time of each particle frame, a/U0."""
        return self._part("position/time")

    @property
    def positions(self):
        """(n_frames, n_particles, 3) centres, units of a, wrapped into the cell."""
        return self._part("position/value")

    @property
    def velocities(self):
        """(n_frames, n_particles, 3) velocities, U0."""
        return self._part("velocity/value")

    @property
    def wall_positions(self):
        """(n_wall, 3) fixed wall spheres (empty without a wall)."""
        if "particles/wall/position" in self._f:
            return self._f["particles/wall/position"][()]
        return np.zeros((0, 3))

    @property
    def contact_diagnostics(self):
        """{name: value} of :data:`CONTACT_DIAGNOSTICS` at the last flush (0 if not stored)."""
        g = self._f["granviz"].attrs
        return {k: _from_attr(g[k]) if k in g else 0 for k in CONTACT_DIAGNOSTICS}

    @property
    def overlap_diagnostics(self):
        """Overlap depths at the step ends up to the last flush (``contact="paper"``).

        Returns
        -------
        dict
            ``max`` (deepest overlap, a), ``median`` (of the overlapping
            pair-steps, a, to a bin: :func:`sim.overlap.overlap_median`),
            ``n`` (overlapping pair-steps), ``edges`` (a) and ``counts``;
            zeros and empty lists in a file written before they existed.
        """
        from sim.overlap import overlap_median
        g = self._f["granviz"].attrs
        counts = [int(c) for c in g["overlap_counts"]] if "overlap_counts" in g else []
        edges = [float(e) for e in g["overlap_edges"]] if "overlap_edges" in g else []
        return {"max": float(g["max_overlap"]) if "max_overlap" in g else 0.0,
                "median": overlap_median(counts, edges) if counts else 0.0,
                "n": int(sum(counts)), "edges": edges, "counts": counts}

    @property
    def checkpoint(self):
        """``Simulation.get_state()`` stored at the last flush, or None."""
        slot = _read_commit(self._f)["slot"]
        if slot < 0:
            return None
        try:
            return _read_state(self._f[f"granviz/checkpoint/{slot}"])
        except (OSError, KeyError, ValueError, RuntimeError) as exc:
            raise RunFileError(f"{self.path}: cannot read the checkpoint ({exc})") from None

    @property
    def checkpoint_time(self):
        """Simulated time of the checkpoint, a/U0 (NaN without one)."""
        c = _read_commit(self._f)
        return c["ck_time"] if c["slot"] >= 0 else math.nan

    @property
    def h5(self):
        """The open :class:`h5py.File` (read-only)."""
        return self._f

    def close(self):
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        return (f"RunFile({self.path!r}, n_samples={self.n_samples}, "
                f"n_frames={self.n_frames}, complete={self.complete})")


def open_run(path, *, locking=None):
    """Open a run file for reading; see :class:`RunFile`."""
    return RunFile(path, locking=locking)


def mdanalysis_universe(path):
    """An MDAnalysis Universe over the mobile spheres of a run file.

    MDAnalysis' H5MD reader takes the first group under ``/particles``
    (``all``) and finds the atom count only under ``/particles/trajectory``,
    so the topology is given as a minimal one of ``n`` atoms; the reduced
    units carry no H5MD ``unit`` attribute, so ``convert_units=False``.

    Returns
    -------
    MDAnalysis.Universe
        ``u.trajectory[i].positions`` is frame i, (n_particles, 3), in units of a.
    """
    import MDAnalysis as mda
    with RunFile(path) as rf:
        n = rf.params.n
    return mda.Universe(os.fspath(path), format="H5MD", topology_format="MINIMAL",
                        n_atoms=n, convert_units=False, to_guess=())
