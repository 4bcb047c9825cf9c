"""``casadi-*``: the QP view through CasADi, by Ipopt (``nlpsol``) or a QP plugin (``conic``).

CasADi receives the sparse matrices themselves (``P`` and the gauge row ``1^T`` as sparse
``DM``s built from their CSC arrays), never an element-by-element symbolic expression, so the
model size grows with the number of nonzeros only. The constraint ``1^T x = 0`` makes x the
minimum-norm optimum.

- ``casadi-ipopt``: ``nlpsol`` with ``f = 1/2 bilin(P, x, x) + q^T x``; Ipopt is told the
  problem's Hessian and Jacobian are constant (``hessian_constant``, ``jac_c_constant``,
  ``jac_d_constant``), which is true of a QP and saves it re-evaluations.
- ``casadi-osqp``, ``casadi-qpoases``, ``casadi-highs``, ``casadi-proxqp``, ``casadi-daqp``:
  ``conic`` with that plugin. qpOASES and DAQP are dense active-set methods, meant for small
  problems.

Options set here: ``error_on_fail`` off, so a backend failure comes back as an honest
status instead of an exception; console output silenced (Ipopt ``print_level 0`` and
``sb yes``; ``print_time`` off; qpOASES ``printLevel none``, and its licence banner, which it
prints regardless, is discarded; OSQP ``verbose`` off; HiGHS ``output_flag`` off); and DAQP's
proximal-point mode (``eps_prox 1e-6``), since DAQP needs a strictly convex Hessian and
``P = 2 L`` is only semidefinite. ``backend_options`` are merged into the CasADi options
dict unchanged
(e.g. ``{"ipopt.tol": 1e-12}`` or ``{"osqp": {"eps_abs": 1e-9}}``). Build time is the
construction of the CasADi function, solve time its call.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from relest_opt import Outcome, Problem, Solver, options
from relest_opt.kit import TOL_OPTION


@dataclass
class Model:
    function: Any
    arguments: dict[str, Any]


def to_dm(matrix: sp.sparray) -> Any:
    """A scipy sparse matrix as a sparse CasADi DM (same pattern, same values)."""
    import casadi

    csc = sp.csc_array(matrix)
    csc.sort_indices()
    pattern = casadi.Sparsity(csc.shape[0], csc.shape[1], csc.indptr.tolist(), csc.indices.tolist())
    return casadi.DM(pattern, csc.data.tolist())


@contextlib.contextmanager
def _native_stdout_discarded() -> Iterator[None]:
    """Discard console output for the duration: CasADi relays native output through
    ``sys.stdout``, other C code writes to file descriptor 1 directly."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink):
            os.dup2(sink.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = {**merged[key], **value}
        else:
            merged[key] = value
    return merged


class _Casadi(Solver):
    requires = ("casadi",)
    backend = "casadi"
    plugin: ClassVar[str]
    quiet: ClassVar[Mapping[str, Any]] = {}
    schema: Mapping[str, Any] = {
        "backend_options": options.Backend(None, "merged into the CasADi options dict"),
        "tol": TOL_OPTION,
    }

    @classmethod
    def unavailable_reason(cls) -> str | None:
        reason = super().unavailable_reason()
        if reason:
            return reason
        import casadi

        if not cls._has_plugin(casadi):
            return f"this casadi build has no {cls.plugin} plugin"
        return None

    @classmethod
    def _has_plugin(cls, casadi: Any) -> bool:
        return bool(casadi.has_conic(cls.plugin))

    def _options(self, options: Mapping[str, Any]) -> dict[str, Any]:
        return _merge({"error_on_fail": False, **self.quiet}, options["backend_options"])

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Model:
        import casadi

        qp = problem.quadratic
        H, A = to_dm(qp.P), to_dm(qp.gauge_row)
        function = casadi.conic(
            "relest", self.plugin, {"h": H.sparsity(), "a": A.sparsity()}, self._options(options)
        )
        arguments = {"h": H, "g": casadi.DM(np.asarray(qp.q)), "a": A, "lba": 0, "uba": 0}
        return Model(function, arguments)

    def run(self, problem: Problem, model: Model, options: Mapping[str, Any]) -> Outcome:
        result = model.function(**model.arguments)
        stats = model.function.stats()
        success = bool(stats.get("success", False))
        status = str(stats.get("return_status", stats.get("success")))
        iterations = stats.get("iter_count", stats.get("iterations"))
        return Outcome(
            x=np.asarray(result["x"]).ravel(),
            claimed_converged=success,
            backend_status=status,
            iterations=int(iterations) if _is_count(iterations) else None,
            message="" if success else f"CasADi {self.plugin} status {status}",
            info={"plugin": self.plugin},
        )


def _is_count(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 0


class CasadiIpopt(_Casadi):
    name = "casadi-ipopt"
    summary = "CasADi nlpsol with Ipopt (interior point NLP)"
    plugin = "ipopt"
    quiet: ClassVar[Mapping[str, Any]] = {
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        "ipopt.hessian_constant": "yes",
        "ipopt.jac_c_constant": "yes",
        "ipopt.jac_d_constant": "yes",
    }

    @classmethod
    def _has_plugin(cls, casadi: Any) -> bool:
        return bool(casadi.has_nlpsol("ipopt"))

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Model:
        import casadi

        qp = problem.quadratic
        x = casadi.MX.sym("x", problem.n)
        objective = 0.5 * casadi.bilin(to_dm(qp.P), x, x) + casadi.dot(casadi.DM(qp.q), x)
        nlp = {"x": x, "f": objective, "g": casadi.sum1(x)}
        function = casadi.nlpsol("relest", "ipopt", nlp, self._options(options))
        return Model(function, {"x0": 0, "lbg": 0, "ubg": 0})


class CasadiOSQP(_Casadi):
    name = "casadi-osqp"
    summary = "CasADi conic with OSQP"
    plugin = "osqp"
    quiet: ClassVar[Mapping[str, Any]] = {"osqp": {"verbose": False}, "print_time": False}
    tight_options: ClassVar[Mapping[str, Any]] = {
        "backend_options": {"osqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "polish": True}}
    }


class CasadiQpoases(_Casadi):
    name = "casadi-qpoases"
    summary = "CasADi conic with qpOASES (dense active set)"
    plugin = "qpoases"
    quiet: ClassVar[Mapping[str, Any]] = {"printLevel": "none", "print_time": False}

    def build(self, problem: Problem, options: Mapping[str, Any]) -> Model:
        with _native_stdout_discarded():
            return super().build(problem, options)

    def run(self, problem: Problem, model: Model, options: Mapping[str, Any]) -> Outcome:
        with _native_stdout_discarded():
            return super().run(problem, model, options)


HIGHS_TIME_LIMIT = 300.0  # seconds


class CasadiHighs(_Casadi):
    name = "casadi-highs"
    summary = "CasADi conic with HiGHS"
    plugin = "highs"
    # HiGHS's QP solver can cycle without end on ill-conditioned tiny problems (seen: 5 nodes,
    # weights over 1e-12..5e3, 15 min at 100% CPU, uninterruptible native code): a time limit
    # by default makes that a "Time limit reached" not_converged (backend_options overrides).
    quiet: ClassVar[Mapping[str, Any]] = {
        "highs": {"output_flag": False, "time_limit": HIGHS_TIME_LIMIT},
        "print_time": False,
    }
    tight_options: ClassVar[Mapping[str, Any]] = {
        "backend_options": {"highs": {"qp_regularization_value": 0.0}}
    }


class CasadiProxqp(_Casadi):
    name = "casadi-proxqp"
    summary = "CasADi conic with PROXQP (proximal augmented Lagrangian)"
    plugin = "proxqp"
    quiet: ClassVar[Mapping[str, Any]] = {"print_time": False}
    tight_options: ClassVar[Mapping[str, Any]] = {"backend_options": {"proxqp": {"eps_abs": 1e-11}}}


class CasadiDaqp(_Casadi):
    name = "casadi-daqp"
    summary = "CasADi conic with DAQP (dense active set)"
    plugin = "daqp"
    quiet: ClassVar[Mapping[str, Any]] = {"print_time": False, "daqp": {"eps_prox": 1e-6}}
    tight_options: ClassVar[Mapping[str, Any]] = {"backend_options": {"daqp": {"eps_prox": 1e-12}}}
