"""``relest-opt solve``: one problem (simulated, a file or a data set) with one solver; exit 1
when the estimate did not converge."""

from __future__ import annotations

import argparse
from pathlib import Path

from relest_opt.cli import arguments, helpers

NAME = "solve"
HELP = "solve one problem (simulated, a file or a data set) with one solver"
EXAMPLES = (
    "relest-opt solve --graph grid:30:30 --solver sigma-eta -o max_iter=5000",
    "relest-opt solve --measurements meas.csv --solver auto --output est.csv",
    "relest-opt solve --measurements w100.graph --solver sparse-direct --output poses.csv",
    "relest-opt solve --measurements sphere2500.g2o --solver auto --refine gauss-newton",
)
# the Record fields of the table (the whole Record with --json)
FIELDS = (
    "solver",
    "status",
    "converged",
    "residual",
    "iterations",
    "build_time",
    "solve_time",
    "backend",
    "backend_version",
    "backend_status",
    "gauge",
    "message",
)
# and, for a distributed scheme, what its agents sent (core/communication.py)
COMMUNICATION_FIELDS = ("rounds", "messages", "scalars", "bits")


def register(parser: argparse.ArgumentParser) -> None:
    arguments.source(parser)
    arguments.anchors(parser)
    parser.add_argument("--solver", required=True, help="solver name (relest-opt solvers)")
    parser.add_argument("--states", action="store_true", help="print the estimate")
    parser.add_argument(
        "--refine",
        choices=("lago", "gauss-newton"),
        help="pose graphs: after the linear stages, LAGO's second stage (2-D) or one "
        "Gauss-Newton step on the full poses (2-D, 3-D) (default: neither)",
    )
    arguments.output(parser, "node,estimate rows")
    arguments.options(parser)
    arguments.accuracy(parser)
    arguments.simulation(parser)
    arguments.json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from relest_opt.core.record import Record
    from relest_opt.core.registry import get_solver
    from relest_opt.core.solve import solve
    from relest_opt.kit.tables import format_table

    helpers.check_output(args)
    if helpers.whole_pose_graph(args):
        return _poses(args)
    if args.refine:
        raise helpers.UsageError(
            f"--refine {args.refine}: refines a pose graph's poses (a g2o or TORO file read "
            "whole, without --coordinate); this problem is scalar"
        )
    problem = helpers.problem_from(args, args.solver)
    options = helpers.options_by_solver(args.option, [args.solver])[args.solver]
    tier = get_solver(args.solver).tier_options(args.accuracy)
    sol = solve(problem, args.solver, **{**tier, **options})
    record = Record.from_solution(sol).describe(problem)
    code = 0 if sol.converged else 1  # the job is a converged estimate; say it failed
    if args.output:
        helpers.write_estimate(Path(args.output), problem, sol.x)
    if args.json:
        states = problem.states_by_label(sol.x) if args.states else None
        helpers.print_json({**record.as_dict(), "x": states})
        return code
    print(helpers.problem_line(record))
    shown = FIELDS + (COMMUNICATION_FIELDS if sol.communication is not None else ())
    print(format_table(["field", "value"], [[k, getattr(record, k)] for k in shown]))
    if args.states:
        print()
        rows = [[node, _exact(x)] for node, x in problem.states_by_label(sol.x).items()]
        print(format_table(["node", "x"], rows))  # every digit: a table is read back too
    return code


def _poses(args: argparse.Namespace) -> int:
    """A pose graph estimated whole (:func:`relest_opt.posegraph.pose_graph`): a row per
    stage, ``--output`` pose rows (``node,x,y,heading`` in 2-D, ``node,x,y,z,qx,qy,qz,qw`` in
    3-D); exit 1 unless both stages converged."""
    from relest_opt import posegraph
    from relest_opt.core.record import Record
    from relest_opt.kit.tables import format_table

    if args.anchor:
        raise helpers.UsageError("--anchor: a pose graph is estimated with its first pose at "
                                 "the origin; give --coordinate for a scalar problem")  # fmt: skip
    poses = posegraph.pose_graph(
        args.measurements,
        solver=args.solver,
        format=args.format,
        order=args.order,
        refine=args.refine,
    )
    stages = {"orientations": poses.orientations.solution, "positions": poses.solution}
    converged = all(s is None or s.converged for s in stages.values())
    if args.output:
        helpers.write_poses(Path(args.output), poses)
    graph = poses.graph
    if args.json:
        records = {
            name: Record.from_solution(s).as_dict() for name, s in stages.items() if s is not None
        }
        helpers.print_json(
            {"poses": graph.n, "edges": graph.m, "dim": graph.dim, **records,
             "refined": poses.refined, "seconds": poses.seconds, "origin": graph.origin}
        )  # fmt: skip
        return 0 if converged else 1
    print(
        f"{args.measurements}: {graph.dim}-D pose graph, {graph.n} poses, {graph.m} edges "
        f"({graph.origin['format']}; information {graph.origin['information']})"
    )
    rows = []
    for name, s in stages.items():
        if s is None:  # 3-D rotations: one projected linear solve, not a judged problem
            rows.append([name, "chordal, projected", "-", "-", f"{poses.seconds[name]:.3f}"])
            continue
        bound = getattr(s.error_bound, "value", s.error_bound)
        rows.append([name, s.status, f"{s.residual:.3g}", f"{bound:.3g}" if bound is not None
                     else "-", f"{poses.seconds[name]:.3f}"])  # fmt: skip
    if poses.refined:  # a nonlinear step after the judged stages: its own residual, no bound
        refined, seconds = poses.refined, poses.seconds["refine"]
        rows.append([f"refine ({refined['method']})", "not judged (nonlinear)",
                     f"{refined['residual']:.3g}", "-", f"{seconds:.3f}"])  # fmt: skip
    print(format_table(["stage", "status", "residual", "error bound", "seconds"], rows))
    return 0 if converged else 1


def _exact(x: object) -> str:
    """A state with every digit it has (the shortest text that reads back the same float;
    a vector state's coordinates separated by spaces)."""
    import numpy as np

    values = np.atleast_1d(np.asarray(x, dtype=float))
    return " ".join(repr(float(v)) for v in values)
