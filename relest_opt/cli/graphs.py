"""``relest-opt graphs``: the graph families a ``--graph SPEC`` can name, with their specs."""

from __future__ import annotations

import argparse
import inspect
import re

from relest_opt.cli import arguments, helpers

NAME = "graphs"
HELP = "the graph families of --graph, with their specs"
EXAMPLES = ("relest-opt graphs", "relest-opt solve --graph grid:30:30 --solver auto")


def register(parser: argparse.ArgumentParser) -> None:
    arguments.json_flag(parser)


def run(args: argparse.Namespace) -> int:
    from relest_opt.graphs import FAMILIES, spec_usage
    from relest_opt.kit.tables import format_table

    rows = [[name, spec_usage(name), _summary(family)] for name, family in FAMILIES.items()]
    if args.json:
        keys = ("family", "spec", "what")
        helpers.print_json({"graphs": [dict(zip(keys, row, strict=True)) for row in rows]})
        return 0
    print(format_table(["family", "spec", "what"], rows))
    return 0


def _summary(family: object) -> str:
    """The first sentence of a family's docstring (its index builder's, where the graph
    builder only wraps it), without reST markup."""
    text = inspect.getdoc(family.build) or ""  # type: ignore[attr-defined]
    index = getattr(family, "build_index", None)
    if text.startswith(":func:") and index is not None:
        text = inspect.getdoc(index) or ""
    paragraph = " ".join(text.split("\n\n")[0].split())
    return re.split(r"[.:;]\s+(?=[A-Z(])", paragraph)[0].replace("``", "").rstrip(".:;")
