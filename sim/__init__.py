"""sim: numba core of the periodic Stokesian-dynamics pipe-flow simulation.

No UI and no file I/O; never imports granviz or app. Public API:
:class:`SimParams`, :class:`Simulation`, and :mod:`sim.hydro`
(``periodic_mobility``, ``terminal_velocities``, ``two_sphere_resistance``).

Modules, one idea each: ``params`` (validated parameters), ``cell``
(wrapping, minimum image), ``ewald`` (periodic RPY mobility, Beenakker
1986), ``mobility`` (fast-path table of the pair mobility), ``lubrication``
(Jeffrey & Onishi 1984 functions), ``resistance`` (Stokesian-dynamics
lubrication assembly, Brady & Bossis 1988), ``linalg`` (Cholesky solves),
``hydro`` (terminal velocities), ``pipe`` (the O(N) path of long narrow
pipes), ``integrate`` (exact relaxation update),
``collisions`` (event-driven contacts, cell list along z), ``overlap`` (the
paper's own stepping: overlap allowed, velocity-only impulses), ``placement``
(initial state), ``simulation`` (the loop).
"""

import importlib

from .params import CONTACT_MODES, HYDRO_LEVELS, PRESETS, SimParams

__all__ = [
    "CONTACT_MODES",
    "HYDRO_LEVELS",
    "PRESETS",
    "SampleBatch",
    "SimParams",
    "Simulation",
    "hydro",
]

_SUBMODULES = {"hydro", "ewald", "mobility", "lubrication", "resistance", "linalg",
               "integrate", "collisions", "overlap", "placement", "cell", "simulation", "pipe"}


def __getattr__(name):
    # Lazy, so that `import sim` stays cheap (numba compiles on first use).
    if name == "Simulation":
        from .simulation import Simulation
        return Simulation
    if name == "SampleBatch":
        from .simulation import SampleBatch
        return SampleBatch
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
