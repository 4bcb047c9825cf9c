"""Built-in solvers, one module per family, installed as ``relest_opt.solvers``.

Each registers through the ``relest_opt.solvers`` entry-point group, the same path a
third-party plug-in uses, and depends only on the core's public interface and its own backend.

A module that wraps a backend package is named after the package with a trailing underscore
(``cvxpy_.py``, ``clarabel_.py``, ``gtsam_.py``), so that inside it ``import cvxpy`` is the
backend and never this module; a module of relest-opt's own methods has a plain name
(``krylov.py``, ``distributed.py``).
"""
