"""Studies beyond the paper's runs: the St' x N sweep on Dask
(:mod:`granviz.studies.sweep`)."""
