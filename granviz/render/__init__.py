"""Pictures: PyVista particle images (:mod:`granviz.render.particles`),
matplotlib figures (:mod:`granviz.render.figures`) and the headless
three-panel screenshot (:mod:`granviz.render.screenshot`)."""
