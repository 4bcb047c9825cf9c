"""The benchmark lab: isolated runs (:mod:`~relest_opt.bench.runner`), sweep definitions and
the one sweep engine (:mod:`~relest_opt.bench.sweep`, definitions in ``benchmarks/sweeps/``),
the SQLite results store, local and Dask executors, the side-by-side speed ratios,
``compare`` (every solver on one problem), the regression gate and the one confidence
interval of a median time every report shows (:mod:`~relest_opt.bench.intervals`). It
reads solvers only through the core."""
