"""``relest-opt spectral --graph SPEC``: the spectral summary of a graph (Sec. IV)."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "spectral"
HELP = "spectral summary of a graph (Sec. IV)"
EXAMPLES = ("relest-opt spectral --graph circulant:36:1,2",)


def epilog() -> str:
    """Every graph family's spec, from the one registry of names."""
    from relest_opt.graphs import FAMILIES, spec_usage

    return "graph families:\n" + "\n".join(f"  {spec_usage(name)}" for name in FAMILIES)


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--graph", required=True, help="graph spec, e.g. ring:36 (families below)")
    parser.add_argument(
        "--method",
        default="auto",
        choices=["auto", "dense", "sparse"],
        help="eigensolver: dense eigvalsh, sparse Lanczos, or auto (dense up to 1000 nodes)",
    )
    arguments.json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from relest_opt.core.spectral import spectral_summary
    from relest_opt.graphs import from_spec
    from relest_opt.kit.tables import format_table

    summary = spectral_summary(from_spec(args.graph), method=args.method)
    if args.json:
        helpers.print_json({"graph": args.graph, **summary.as_dict()})
        return 0
    print(f"graph {args.graph}")
    print(format_table(["quantity", "value"], list(summary.as_dict().items()), digits=10))
    return 0
