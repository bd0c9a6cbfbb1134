"""Benchmarks: figures printed or written by ``granviz bench``, never timed tests.

- :mod:`granviz.bench.core` - the speed of the simulation core
  (``granviz bench core``).
- :mod:`granviz.bench.charts` - the four speed-against-accuracy charts
  (``granviz bench --out DIR``), one module each over the measuring core
  :mod:`granviz.bench.measure`: :mod:`~granviz.bench.accuracy_cost`,
  :mod:`~granviz.bench.time_step`, :mod:`~granviz.bench.scaling`,
  :mod:`~granviz.bench.peers`.
- :mod:`granviz.bench.ewald_numpy` - the plain numpy twins of the Ewald sum
  and of the terminal velocities, the slow references of benches and tests.
"""
