"""The live Panel dashboard of granviz (``granviz serve``).

One module per job:

- :mod:`app.server` -- the Panel server (offline resources, the cap on
  simulations, ``/granviz/status``);
- :mod:`app.dashboard` -- one browser tab: what its widgets do, the
  periodic update (5 Hz), saving, replay;
- :mod:`app.choices` -- the menus (presets from ``sim.PRESETS``, St' grid,
  hydrodynamics and its ``auto`` hook) and the URL arguments;
- :mod:`app.widgets` -- the widgets, panels, message bar and page layout;
- :mod:`app.replay` -- a run file's data for replay;
- :mod:`app.phase` -- the phase-diagram panel (a sweep's St' x N; a click
  runs a cell live);
- :mod:`app.plots` -- the kymograph and spectrum figures, updated in place;
- :mod:`app.session` -- the threads behind a tab and the simulation cap;
- :mod:`app.worker` -- the simulation thread (steps, samples, publishes);
- :mod:`app.rendering` -- the render thread (owns the PyVista plotter);
- :mod:`app.analysis` -- the running spectrum, alpha, V-bar, V_c (and their
  thread);
- :mod:`app.buffer` -- the lock-protected hand-over between those threads
  and the tab;
- :mod:`app.threads` -- the render and analysis threads' lower priority.

The headless Chromium helpers and the dashboard's benchmark (update rate,
simulation speed, slider latency, memory) sit above this package, with the
command line: :mod:`granviz.cli.browser`, :mod:`granviz.cli.dashboard_bench`.

Data flow: :class:`sim.Simulation` -> worker thread -> buffer -> (render and
analysis threads) -> periodic callback -> Bokeh models -> browser. Only the
periodic callback and widget callbacks touch Bokeh models, always on the
tab's own thread.
"""
