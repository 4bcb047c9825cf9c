"""The argument groups that several commands share, each declared once.

A command module calls these in its ``register(parser)``: the problem's source (``--graph``,
``--measurements``, ``--dataset`` and how to read a file), the simulation (``--seed``,
``--noise``, outliers), known nodes (``--anchor``), solver options (``-o``), the accuracy tier,
``--json``, ``--output FILE``, and the folders and stores a command writes. Nothing here imports
more than ``argparse``: building the parser must stay cheap (``relest-opt --help``).
"""

from __future__ import annotations

import argparse
from typing import Any

from relest_opt.core.tiers import ACCURACY_TIERS

# Where commands write unless told: never the committed reports/ (regenerating those takes an
# explicit --out reports/NAME), and ignored by git, so trying a command leaves a clone clean.
OUTPUT = "relest-output"
STORE = f"{OUTPUT}/results.sqlite"

GRAPH_HELP = "graph spec, e.g. ring:36, er:36:0.2:seed=3 (families: relest-opt graphs)"
OPTION_HELP = (
    "solver option [SOLVER.]KEY=VALUE, repeatable; without SOLVER. it goes to every solver "
    "of the command that accepts it (e.g. -o max_iter=500 -o osqp.eps_abs=1e-9); "
    "'relest-opt solvers --options NAME' lists a solver's options"
)


def source(parser: argparse.ArgumentParser, *, required: bool = True, **graph: Any) -> None:
    """``--graph SPEC`` | ``--measurements FILE`` | ``--dataset NAME`` (one of them), with
    ``--format``, ``--coordinate`` and ``--frame`` for files; ``graph``: ``--graph``'s
    keywords (its help by default: simulated measurements of a spec)."""
    group = parser.add_mutually_exclusive_group(required=required)
    group.add_argument("--graph", **{"help": f"{GRAPH_HELP}; simulated measurements", **graph})
    group.add_argument(
        "--measurements",
        metavar="FILE",
        help="your measurements: CSV with header i,j,value[,weight], or a 2-D or 3-D pose "
        "graph (g2o: EDGE_SE2, EDGE_SE3:QUAT; TORO: EDGE2, EDGE3; city10000)",
    )
    group.add_argument("--dataset", metavar="NAME", help="a shipped data set (relest-opt datasets)")
    parser.add_argument(
        "--format",
        choices=("csv", "g2o", "toro", "city10000"),
        help="file format (default: guessed)",
    )
    parser.add_argument(
        "--order",
        choices=("g2o", "toro"),
        help="pose graphs: the information's order on TORO EDGE2 lines (default: toro for "
        ".graph/.toro files, g2o otherwise, as GTSAM's readG2o)",
    )
    parser.add_argument(
        "--coordinate",
        choices=("x", "y"),
        help="2-D pose graphs: estimate one translation coordinate as a scalar problem, the "
        "file's headings taken as known (default: every pose, orientations first, then the "
        "positions with their full information)",
    )
    parser.add_argument(
        "--frame",
        choices=("world", "local"),
        default="world",
        help="pose graphs: translations rotated into the world frame by the file's headings, "
        "or taken as written (local) (default world)",
    )


def simulation(parser: argparse.ArgumentParser, *, outliers: bool = True) -> None:
    """``--seed``, ``--noise`` and (unless ``outliers=False``) the planted gross errors."""
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    parser.add_argument(
        "--noise",
        default="uniform",
        help="noise model: uniform[:a], gaussian[:sigma], none (default uniform)",
    )
    if not outliers:
        return
    parser.add_argument(
        "--outliers",
        type=float,
        default=0.0,
        help="simulation: fraction of measurements that are gross errors (default 0)",
    )
    parser.add_argument(
        "--outlier-scale",
        type=float,
        default=10.0,
        help="simulation: gross errors are U(-S, S) (default 10)",
    )


def anchors(parser: argparse.ArgumentParser, which: str = "") -> None:
    """``--anchor LABEL[=VALUE]``, read by :func:`relest_opt.cli.helpers.anchor_values`."""
    parser.add_argument(
        "--anchor",
        action="append",
        metavar="LABEL[=VALUE]",
        help=f"a known node, repeatable{which}; without =VALUE a simulated node's true state",
    )


def options(parser: argparse.ArgumentParser) -> None:
    """``-o [SOLVER.]KEY=VALUE``, read by :func:`relest_opt.cli.helpers.options_by_solver`."""
    parser.add_argument(
        "-o",
        "--option",
        action="append",
        default=[],
        metavar="[SOLVER.]KEY=VALUE",
        help=OPTION_HELP,
    )


def accuracy(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--accuracy",
        choices=ACCURACY_TIERS,
        default="default",
        help="accuracy tier: the backends' defaults, high (tight settings, tol 1e-8) or low "
        "(tol 1e-4) (default: %(default)s)",
    )


def json_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print JSON")


def output(parser: argparse.ArgumentParser, what: str) -> None:
    """``--output FILE``: one CSV file, checked before any work (:func:`helpers.check_output`)."""
    parser.add_argument("--output", metavar="FILE", help=f"write {what} (CSV)")


def out_folder(parser: argparse.ArgumentParser, folder: str) -> None:
    """``--out DIR``: a report's folder, under :data:`OUTPUT` unless told."""
    parser.add_argument("--out", default=f"{OUTPUT}/{folder}", help="output folder")


def store(parser: argparse.ArgumentParser, default: str = STORE) -> None:
    parser.add_argument("--store", default=default, help="SQLite results store")


def at_least_one(text: str) -> int:
    """An ``argparse`` type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"an integer >= 1, got {value}")
    return value
