"""Replaying a run file in the dashboard: the file's data and what to show at a time.

:func:`load_replay` reads a granviz run file (:func:`granviz.runs.runfile.open_run`)
into a :class:`ReplayData`; the dashboard then shows, for the replay time t,
the last particle frame at or before t (:meth:`ReplayData.frame_index`), the
kymograph of the window ending at that frame and the spectrum of the samples
up to it (:meth:`ReplayData.sample_end`). No Panel here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ReplayData", "load_replay"]


@dataclass(frozen=True, eq=False)
class ReplayData:
    """A run file's samples and frames, as the replay uses them.

    Attributes
    ----------
    label : str
        What the dashboard calls the file (its name, or the upload's).
    params : sim.SimParams
    box : numpy.ndarray, shape (3,)
        Cell sides, a.
    dt_sample : float
        Sampling interval, a/U0.
    times : numpy.ndarray, shape (T,)
        Sample times, a/U0.
    kymo : numpy.ndarray, shape (T, n_bins)
    slab : numpy.ndarray, shape (T, n_slabs)
    v_bar : numpy.ndarray, shape (T,)
        Mean settling speed, U0.
    frame_times : numpy.ndarray, shape (F,)
        Times of the particle frames, a/U0.
    positions, velocities : numpy.ndarray, shape (F, N, 3)
    wall : numpy.ndarray, shape (M, 3)
        Fixed wall spheres.
    slab_height : float
        Height of one slab, a.
    n_event_cap_hits : int
        Steps of the run that reached the cap on contact events, as the file
        recorded them at its last flush (for the whole file, not per frame).
    """

    label: str
    params: object
    box: np.ndarray
    dt_sample: float
    times: np.ndarray
    kymo: np.ndarray
    slab: np.ndarray
    v_bar: np.ndarray
    frame_times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    wall: np.ndarray
    slab_height: float
    n_event_cap_hits: int = 0

    @property
    def frame_step(self):
        """Median interval of the frames, a/U0 (1 for a single frame)."""
        ft = self.frame_times
        return float(np.median(np.diff(ft))) if len(ft) > 1 else 1.0

    def frame_index(self, t):
        """Index of the last frame at or before ``t`` (a/U0), clipped to the frames."""
        k = np.searchsorted(self.frame_times, t + 1e-9) - 1
        return int(np.clip(k, 0, len(self.frame_times) - 1))

    def sample_end(self, t):
        """One past the index of the last sample at or before ``t`` (a/U0)."""
        return int(np.searchsorted(self.times, t + 1e-9))


def load_replay(path, label=None):
    """Read the run file ``path`` for replay.

    Raises
    ------
    granviz.runs.runfile.RunFileError
        Not a run file, it holds no frames or no samples to replay, or its
        kymograph skips samples (a long-pipe file, see
        :func:`granviz.runs.storage.plan_storage`).
    OSError, ValueError, KeyError, TypeError
        From reading a damaged file.
    """
    from granviz.runs.runfile import RunFileError, open_run

    label = path if label is None else label
    with open_run(path) as rf:
        if rf.kymograph_every != 1:
            # the replay's kymograph panel and spectrum follow the sample rows
            raise RunFileError(f"{label} keeps a kymograph row every {rf.kymograph_every} "
                               "samples; replay needs one at every sample")
        data = ReplayData(
            label=label, params=rf.params, box=rf.box, dt_sample=rf.dt_sample,
            times=rf.sample_times, kymo=rf.kymograph, slab=rf.slab_density, v_bar=rf.v_bar,
            frame_times=rf.frame_times, positions=rf.positions, velocities=rf.velocities,
            wall=rf.wall_positions,
            slab_height=float(rf.box[2]) / max(1, rf.slab_density.shape[1]),
            n_event_cap_hits=int(rf.contact_diagnostics["n_event_cap_hits"]))
    if len(data.frame_times) == 0:
        raise RunFileError(f"{label} holds no particle frames to replay")
    if len(data.times) == 0:
        raise RunFileError(f"{label} holds no samples to replay")
    return data
