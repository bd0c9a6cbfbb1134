"""Benchmarks: the speed of the core (:mod:`granviz.bench.core`) and the
speed-against-accuracy charts (:mod:`granviz.bench.charts`)."""
