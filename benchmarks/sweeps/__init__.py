"""Sweep definitions (``relest-opt bench NAME``), installed as ``relest_opt.bench.sweeps`` so
that they are found from any directory; the format is in :mod:`relest_opt.bench.sweep`."""
