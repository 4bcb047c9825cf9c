"""The benchmark lab: isolated runs (:mod:`~relest_opt.bench.runner`), sweep definitions and
the one sweep engine (:mod:`~relest_opt.bench.sweep`, definitions in ``benchmarks/sweeps/``),
the SQLite results store, local and Dask executors, the side-by-side speed ratios, and
``compare`` (every solver on one problem). It reads solvers only through the core."""
