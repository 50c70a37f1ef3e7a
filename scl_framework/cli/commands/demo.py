"""``scl demo``: the quick reproduction on the embedded defaults (``scl reproduce --quick``)."""
from __future__ import annotations

from scl_framework.cli.commands.reproduce import add_reproduce_args, execute


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="a quick reproduction of the paper's table (~10 min on 2 cores)")
    add_reproduce_args(parser, out="demo", command="demo")
    parser.set_defaults(func=run, quick=True)


def run(args) -> int:
    args.quick = True
    execute(args)
    return 0
