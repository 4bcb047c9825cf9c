"""``relest-opt scaling``: build and solve time against size, the sweep definition
``backends`` (narrowed by the options) run by the sweep engine, then its report."""

from __future__ import annotations

import argparse

from relest_opt.cli import arguments, helpers

NAME = "scaling"
HELP = "build/solve time against size: the backends sweep, then its report"
EXAMPLES = ("relest-opt scaling --family grid --sizes 100,1000 --solver cg",)


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--family", help="comma-separated subset of grid, regular (default both)")
    parser.add_argument("--sizes", help="comma-separated sizes (default: backends.toml's)")
    parser.add_argument("--solver", action="append", help="restrict to these solvers (repeatable)")
    arguments.options(parser)
    parser.add_argument("--time-limit", type=float, default=60.0, help="seconds per run")
    parser.add_argument("--memory-gib", type=float, default=8.0, help="address-space limit per run")
    parser.add_argument("--seed", type=int, default=0, help="problem seed")
    arguments.store(parser, f"{arguments.OUTPUT}/scaling.sqlite")
    arguments.out_folder(parser, "backends")


def run(args: argparse.Namespace) -> int:
    from relest_opt.bench.sweep import parse_definition, read_definition
    from relest_opt.reports import backends

    data, source = read_definition("backends")
    known = [g["family"] for g in data["graphs"]]
    families = args.family.split(",") if args.family else known
    unknown = sorted(set(families) - set(known))
    if unknown:
        raise helpers.UsageError(
            f"unknown family {', '.join(unknown)}; the backends sweep has {', '.join(known)}"
        )
    sizes = [_size(size) for size in args.sizes.split(",")] if args.sizes else None
    data["graphs"] = [
        {**g, "sizes": sizes or g["sizes"]} for g in data["graphs"] if g["family"] in families
    ]
    if args.solver:
        data["solvers"] = [{"name": name} for name in args.solver]
    names = [entry["name"] for entry in data["solvers"]]
    options = helpers.options_by_solver(args.option, list(dict.fromkeys(names)))
    for entry in data["solvers"]:
        entry["options"] = {**entry.get("options", {}), **options[entry["name"]]}
    data.update(seeds=[args.seed], time_limit=args.time_limit, memory_limit_gib=args.memory_gib)
    definition = parse_definition(data, source=source)  # every entry checked before any run
    out = helpers.out_folder(args)
    records = helpers.sweep_records(definition, args.store)
    settings = {
        "families": ",".join(families),
        "sizes": args.sizes or "as in backends.toml",
        "seed": args.seed,
        "time limit s": args.time_limit,
        "memory limit GiB": args.memory_gib,
    }
    return helpers.wrote(backends.write(out, records, settings, helpers.command_line()))


def _size(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise helpers.UsageError(f"--sizes takes integers, got {text!r}") from None
