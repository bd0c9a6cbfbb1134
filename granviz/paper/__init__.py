"""The paper, Ichiki (1995): its constants and Table I
(:mod:`granviz.paper.table1`), the Table II statistics
(:mod:`granviz.paper.table2`), the HTML report
(:mod:`granviz.paper.report`) and ``granviz reproduce``
(:mod:`granviz.paper.reproduce`)."""
