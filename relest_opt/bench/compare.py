"""Run every available solver on one problem and check each against a reference.

This is what ``relest-opt compare`` prints. A solver that is unavailable, refuses the
problem (e.g. ``pinv`` on a graph too large for dense memory) or fails is listed with the
reason instead of stopping the comparison. Each row is a :class:`~relest_opt.core.record.Record`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from relest_opt.core.agreement import agreement
from relest_opt.core.errors import InvalidProblem, RelestError
from relest_opt.core.interface import Solution, Solver
from relest_opt.core.problem import Problem
from relest_opt.core.record import Record
from relest_opt.core.registry import (
    least_squares_solvers,
    registered_names,
    solver_info,
    unknown_solver_message,
)
from relest_opt.core.solve import solve

REFERENCES = ("pinv", "sparse-direct")
# the agreement each tier asks for (relative to the reference's spread): at the low tier's
# residual 1e-4 an estimate can be off by 1e-2 and still be certified (core.certify)
AGREEMENT_RTOL = {"default": 1e-6, "high": 1e-6, "low": 1e-2}
OFFSET_NOTE = "offset: degree-weighted gauge of the distributed scheme (docs/design.md)"


@dataclass(frozen=True)
class Comparison:
    """All rows for one problem; ``reference`` names the solver the rows are checked against."""

    reference: str
    problem: Record
    rows: list[Record] = field(default_factory=list)
    accuracy: str = "default"

    def as_dict(self) -> dict[str, Any]:
        problem = {k: getattr(self.problem, k) for k in PROBLEM_FIELDS}
        return {
            "reference": self.reference,
            "accuracy": self.accuracy,
            "problem": problem,
            "rows": [row.as_dict() for row in self.rows],
        }


PROBLEM_FIELDS = ("graph", "n", "edges", "measurements", "seed", "noise")


def compare(
    problem: Problem,
    solvers: Sequence[str] | None = None,
    *,
    reference: str | None = None,
    options: Mapping[str, Mapping[str, Any]] | None = None,
    accuracy: str = "default",
    progress: Callable[[Record], None] | None = None,
) -> Comparison:
    """Solve ``problem`` with each solver and compare with the reference in a common gauge.

    Parameters
    ----------
    solvers
        Names to run (default: every registered solver whose default estimate is the
        least-squares one; unavailable ones get a row saying why). Robust solvers (a robust
        ``loss`` by default: ``irls``, ``gnc``, ...) estimate something else and run only
        when named, or with ``loss="l2"``.
    reference
        Name of the reference solver (default: ``pinv`` where it fits in memory, else
        ``sparse-direct``). It must converge.
    options
        Per-solver options, ``{name: {option: value}}``.
    accuracy
        The accuracy tier every solver but the reference runs at (``default``: the backends'
        own settings; ``high``; ``low``: see ``Solver.accuracy_tiers``); the options above
        go over the tier's.
    progress
        Called with each row as it is made (the command line prints a line per solver).

    A solver that fails where its class says it must (``Solver.expected_failures``, e.g.
    ``gossip-edge``'s ergodic average, which cannot reach a residual of 1e-8 at its default
    budget) gets the declared reason in its note.
    """
    known = registered_names()
    names = least_squares_solvers() if solvers is None else list(solvers)
    unknown = [name for name in names if name not in known]
    if unknown:
        raise InvalidProblem("; ".join(unknown_solver_message(name, known) for name in unknown))
    options = options or {}
    Solver.tier_options(accuracy)  # an unknown tier is refused before any work
    ref_name, ref = _reference(problem, reference, options)
    result = Comparison(
        reference=ref_name, problem=Record(solver="").describe(problem), accuracy=accuracy
    )
    for name in names:
        row = _one(problem, name, ref_name, ref, options.get(name, {}), accuracy)
        result.rows.append(row)
        if progress is not None:
            progress(row)
    return result


def _one(
    problem: Problem,
    name: str,
    ref_name: str,
    ref: Solution,
    options: Mapping[str, Any],
    accuracy: str,
) -> Record:
    info = solver_info(name)
    if not info.available:
        return Record(name, status="unavailable", note=info.reason or "")
    chosen = {**info.solver.tier_options(accuracy), **options}
    try:
        sol = ref if name == ref_name else solve(problem, name, **chosen)
    except InvalidProblem as exc:
        return Record(name, status="refused", note=str(exc))
    except RelestError as exc:
        return Record(name, status="failed", note=str(exc))
    row = _row(problem, ref_name, ref, sol, AGREEMENT_RTOL[accuracy])
    expected = info.solver.expected_failures.get("agrees-regular")
    if expected and not (sol.converged and row.agree):
        row.note = "; ".join(part for part in (row.note, f"expected: {expected}") if part)
    return row


def _reference(
    problem: Problem, reference: str | None, options: Mapping[str, Mapping[str, Any]]
) -> tuple[str, Solution]:
    candidates = [reference] if reference else [r for r in REFERENCES if r in registered_names()]
    reasons = []
    for name in candidates:
        try:
            sol = solve(problem, name, **options.get(name, {}))
        except RelestError as exc:
            reasons.append(f"{name}: {exc}")
            continue
        if sol.converged:
            return name, sol
        reasons.append(f"{name}: {sol.status} ({sol.message})")
    raise InvalidProblem("no reference solution could be computed: " + "; ".join(reasons))


def _row(
    problem: Problem, ref_name: str, ref: Solution, sol: Solution, rtol: float = 1e-6
) -> Record:
    check = agreement(problem, ref, sol, rtol=rtol)
    record = Record.from_solution(sol).add_agreement(check, ref_name)
    record.note = sol.message
    if not record.note and check.predicted_offset is not None and check.offset_removed:
        record.note = OFFSET_NOTE
    return record
