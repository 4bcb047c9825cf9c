"""The library core: the problem and its views, the solver interface and registry, the
option schema, the core's verdict on a result, gauge-aware agreement and the spectral
analysis. It imports nothing from the rest of the package (graphs, kit, bench, reports, the
command line), which all build on it."""
