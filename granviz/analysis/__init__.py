"""Analysis of sampled runs: slab densities and kymographs
(:mod:`granviz.analysis.density`), slab spectra and the alpha fit
(:mod:`granviz.analysis.spectra`)."""
