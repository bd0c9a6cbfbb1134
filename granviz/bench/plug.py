"""``granviz bench plug``: the resting solver timed on saved plug states.

The ratios of ``granviz bench collisions`` follow each code's own
trajectory: any change to the resting solver sends a dense run down
another path, with other plugs, so over a few seeds it cannot resolve a
20 % change of the solver. This bench starts every code from the same
saved states instead (by default ``assets/bench/plug_states.npz``: the
St' = 10, N = 120, 6 x 2 x 320 pipe of ``granviz bench collisions``, seed
0, at t = 1800, 2100 and 2400, where its plug forms and rearranges) and
times ``steps`` steps from each, ``repeats`` times: CPU milliseconds a step
in all, milliseconds a step in contacts (wall clock of the contact part,
``Simulation.timings['collisions']``), and the rest events, collisions and
overlap repairs a step. The work is the same in
every repeat, so the median over repeats compares codes run one after the
other; numba compilation happens in two untimed steps first. Each state is
timed with every rule of deferred rests asked for (``rest_overlap``; by
default 0 and SimParams' default), in turn, so that the two compare
within one run.

``make_states`` writes such a file from any run (``--make-states``).
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

#: the saved states the bench starts from (relative to the working directory)
DEFAULT_STATES = "assets/bench/plug_states.npz"
#: the run they are taken from: ``granviz bench collisions``' N = 120 row, seed 0
DEFAULT_RUN = {"st": 10.0, "n": 120, "box": (6.0, 2.0, 320.0), "dt": 0.3, "seed": 0}
DEFAULT_TIMES = (1800.0, 2100.0, 2400.0)
_ARRAYS = ("xz", "v", "vt", "xz_vt", "rest", "overlap_counts")


def make_states(path, params=None, times=DEFAULT_TIMES, log=print):
    """Run ``params`` (default :data:`DEFAULT_RUN`) and save its state at each of ``times``.

    Parameters
    ----------
    path : str
        The .npz file to write (whole or not at all).
    params : sim.SimParams, optional
    times : sequence of float
        Increasing times, a/U0.

    Returns
    -------
    list of float
        The times of the saved states (the first step at or after each).
    """
    from sim import SimParams, Simulation

    p = params if params is not None else SimParams(**DEFAULT_RUN)
    times = [float(t) for t in times]
    if not times or any(not np.isfinite(t) or t <= 0.0 for t in times) or times != sorted(times):
        raise ValueError(f"times must be increasing and > 0, got {times}")
    s = Simulation(p)
    out = {"params": np.array(json.dumps(p.to_dict()))}
    saved = []
    for k, t in enumerate(times):
        s.run(t)
        st = s.get_state()
        for name in _ARRAYS:
            out[f"{k}_{name}"] = st[name]
        out[f"{k}_scalars"] = np.array(json.dumps(
            {key: val for key, val in st.items() if key not in _ARRAYS}))
        saved.append(s.time)
        log(f"state {k} at t = {s.time:g}: {s.n_resting} resting pairs")
    out["times"] = np.array(saved)
    part = path + ".part.npz"
    np.savez_compressed(part, **out)
    os.replace(part, path)
    return saved


def load_states(path):
    """(SimParams, [(t, state dict), ...]) from a file of :func:`make_states`.

    Raises ValueError (one line) where the file is missing or not such a file.
    """
    from sim import SimParams

    if not os.path.isfile(path):
        raise ValueError(f"no saved plug states at {path} (granviz bench plug --make-states "
                         "writes them)")
    try:
        with np.load(path) as z:
            p = SimParams.from_dict(json.loads(str(z["params"])))
            times = [float(t) for t in z["times"]]
            states = []
            for k, t in enumerate(times):
                st = json.loads(str(z[f"{k}_scalars"]))
                st.update({name: z[f"{k}_{name}"] for name in _ARRAYS})
                states.append((t, st))
    except (KeyError, OSError, ValueError) as exc:
        raise ValueError(f"{path} is not a file of saved plug states: {exc}") from None
    return p, states


def time_states(path=DEFAULT_STATES, steps=60, repeats=3, log=print, rest_overlaps=None):
    """Time ``steps`` steps from every saved state, ``repeats`` times (module docstring).

    ``rest_overlaps``: the values of ``SimParams.rest_overlap`` timed (the
    saved parameters with each; default 0, every rest projected at once,
    and SimParams' default), in turn within each repeat so that their
    ratio is taken within one run.

    Returns
    -------
    list of dict
        One per state and rest_overlap: ``t``, ``rest_overlap``,
        ``n_resting`` at the start, the median ``cpu_ms`` (CPU of the
        process) and ``contacts_ms`` (wall clock of the contact part) a step
        with every repeat's, ``rests``, ``collisions`` and ``repairs`` a
        step, and ``max_overlap`` (a) over the steps.
    """
    from sim import SimParams, Simulation

    if steps < 1 or repeats < 1:
        raise ValueError(f"steps and repeats must be >= 1, got {steps} and {repeats}")
    if rest_overlaps is None:
        rest_overlaps = (0.0, SimParams().rest_overlap)
    p0, states = load_states(path)
    params = [p0.replace(rest_overlap=float(ro)) for ro in rest_overlaps]  # checks each
    out = []
    compiled = set()
    for t, st in states:
        cpu = [[] for _ in params]
        contacts = [[] for _ in params]
        last = [None] * len(params)
        for _ in range(repeats):
            for k, p in enumerate(params):
                if p.rest_overlap not in compiled:
                    Simulation.from_state(p, st).step(2)  # compiles, untimed
                    compiled.add(p.rest_overlap)
                s = Simulation.from_state(p, st)
                s.profile = True
                s.max_overlap = 0.0
                counts = (s.n_rest_events, s.n_collisions, s.n_repairs, s.n_resting)
                c = time.process_time()
                s.step(steps)
                cpu[k].append(1e3 * (time.process_time() - c) / steps)
                contacts[k].append(1e3 * s.timings["collisions"] / steps)
                last[k] = (s, counts)
        for k, p in enumerate(params):
            s, (r0, c0, q0, n_resting) = last[k]
            row = {"t": t, "rest_overlap": p.rest_overlap, "n_resting": n_resting,
                   "steps": steps, "cpu_ms": float(np.median(cpu[k])),
                   "contacts_ms": float(np.median(contacts[k])),
                   "cpu_ms_all": cpu[k], "contacts_ms_all": contacts[k],
                   "rests": (s.n_rest_events - r0) / steps,
                   "collisions": (s.n_collisions - c0) / steps,
                   "repairs": (s.n_repairs - q0) / steps, "max_overlap": s.max_overlap}
            ratio = ""
            if k > 0:
                ratio = f", contacts {row['contacts_ms'] / out[-k]['contacts_ms']:.2f}x the first"
            log(f"  t = {t:7g}, rest_overlap {p.rest_overlap:g}: {n_resting:4d} resting pairs, "
                f"{row['cpu_ms']:6.2f} ms a step, contacts {row['contacts_ms']:6.2f} ms, "
                f"{row['rests']:5.2f} rest events, {row['collisions']:5.2f} collisions, "
                f"{row['repairs']:.2f} repairs a step, deepest overlap {s.max_overlap:.1e} a"
                + ratio)
            out.append(row)
    return out
