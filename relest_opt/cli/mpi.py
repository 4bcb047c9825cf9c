"""``mpiexec -n P relest-opt mpi ...``: a distributed scheme over MPI ranks
(:mod:`relest_opt.parallel.mpi`); rank 0 reports, exit 1 when it did not converge."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from relest_opt.cli import arguments, helpers

NAME = "mpi"
HELP = "a distributed scheme as MPI processes: mpiexec -n P relest-opt mpi ..."
DESCRIPTION = (
    "Run under mpiexec; every rank draws the measurements of --graph and --seed that touch its "
    "block of nodes (the values of Problem.simulate(index_from_spec(SPEC), seed=S)), or reads "
    "the file and keeps those, builds only its rows and exchanges halo states with its "
    "neighbouring ranks; the core's check runs over the ranks; rank 0 reports."
)
EXAMPLES = ("mpiexec -n 2 relest-opt mpi --graph grid:300:300 --solver heavy-ball",)


def epilog() -> str:
    from relest_opt.parallel.mpi import SCHEMES

    return f"schemes: {', '.join(SCHEMES)}"


def interrupted(args: argparse.Namespace) -> str | None:
    """Ctrl-C under mpiexec reaches every rank; rank 0 alone says so (its rank from the
    launcher's environment: MPI itself may be past answering)."""
    from relest_opt.cli.app import interrupted as line

    names = ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK")
    rank = next((os.environ[name] for name in names if name in os.environ), "0")
    return line(args) if rank == "0" else None


def register(parser: argparse.ArgumentParser) -> None:
    arguments.source(parser, help=arguments.GRAPH_HELP)
    parser.add_argument("--solver", required=True, help="a scheme (listed below)")
    arguments.simulation(parser, outliers=False)
    arguments.output(parser, "node,estimate rows")
    arguments.anchors(parser, " (sigma0 and sigma-eta only)")
    parser.add_argument(
        "--partition",
        choices=("contiguous", "metis"),
        default="contiguous",
        help="blocks of node indices, or METIS through pymetis (default %(default)s)",
    )
    parser.add_argument(
        "--exchange",
        choices=("point-to-point", "neighbourhood"),
        default="point-to-point",
        help="halo exchange: Isend/Irecv per neighbouring rank, or one Neighbor_alltoallv "
        "(default %(default)s)",
    )
    arguments.options(parser)
    arguments.json_flag(parser)


def run(args: argparse.Namespace) -> int:
    try:
        from mpi4py import MPI
    except ImportError:
        raise helpers.UsageError(
            "relest-opt mpi needs mpi4py and an MPI: pip install -e '.[mpi]', then "
            "mpiexec -n 2 relest-opt mpi ..."
        ) from None
    from relest_opt.bench.environment import THREAD_VARIABLES
    from relest_opt.core.record import Record
    from relest_opt.kit.tables import format_table
    from relest_opt.parallel import mpi

    comm = MPI.COMM_WORLD
    helpers.check_output(args)
    if comm.Get_rank() == 0 and any(os.environ.get(v) != "1" for v in THREAD_VARIABLES[:2]):
        print(
            "warning: BLAS/OpenMP threads are not pinned; run with OMP_NUM_THREADS=1 "
            "OPENBLAS_NUM_THREADS=1 mpiexec ... (unpinned, 2 ranks on 2 cores measured 8x "
            "slower per iteration)",
            file=sys.stderr,
        )
    problem = _rank_part(comm, args)
    options = helpers.options_by_solver(args.option, [args.solver])[args.solver]
    solution, costs = mpi.run(comm, problem, args.solver, options, exchange=args.exchange)
    if solution is None:  # the other ranks: rank 0 reports
        return 0
    record = Record.from_solution(solution).describe(problem)
    record.graph = args.graph or args.measurements or args.dataset
    if args.output:
        helpers.write_estimate(Path(args.output), problem, solution.x)
    code = 0 if solution.converged else 1
    if args.json:
        helpers.print_json({**record.as_dict(), "mpi": costs})
        return code
    from relest_opt.cli.solve import FIELDS

    print(helpers.problem_line(record))
    rows = [[k, getattr(record, k)] for k in FIELDS] + [[k, v] for k, v in costs.items()]
    print(format_table(["field", "value"], rows))
    return code


def _rank_part(comm: Any, args: argparse.Namespace) -> Any:
    """This rank's part of the problem: of ``--graph`` simulated pair block by pair block
    (never the whole problem's values), or of the file (or data set), which every rank reads
    whole and then drops but for its own pairs."""
    from relest_opt.graphs import index_from_spec
    from relest_opt.parallel import mpi

    if args.graph:
        index = index_from_spec(args.graph)
        return mpi.simulated_part(
            comm, index, args.seed, args.noise, args.partition,
            anchors=lambda truth: helpers.anchor_values(args, index.nodes, truth),
        )  # fmt: skip
    whole = helpers.read(args.measurements, args) if args.measurements else helpers.dataset(args)
    return mpi.part_of(comm, whole, args.partition)
