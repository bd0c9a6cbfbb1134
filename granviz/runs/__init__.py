"""Runs: the sampling grid (:mod:`granviz.runs.sampling`), HDF5 run files
(:mod:`granviz.runs.runfile`), the run loop that writes them
(:mod:`granviz.runs.runner`) and campaigns of many runs
(:mod:`granviz.runs.campaign`)."""
