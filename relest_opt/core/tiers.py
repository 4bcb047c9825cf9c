"""The accuracy tiers a solver runs at (:meth:`relest_opt.Solver.tier_options`): the
backends' own defaults, ``high`` (the solver's tight settings, the core's 1e-8) and ``low``
(1e-4). Names only, in a module that imports nothing, so the command line can offer them
without loading the numerical core."""

ACCURACY_TIERS = ("default", "high", "low")
