"""``scl demo``: the paper's story in a few minutes, on the embedded defaults.

The quick profile on one order (square -> obstacle -> hall), with CV, Vanilla,
EWC, Coreset, SCL and SI+Coreset, two seeds: the first environment's error
drops while it is learned, then Vanilla forgets it and SCL holds. It prints
that story as a table and a paragraph generated from the numbers, the paper's
table, where the square curve is, and how to open the runs in the MLflow UI.
Every ``scl reproduce`` flag can change it (``--seeds 2``, ``--orders ...``).
"""
from __future__ import annotations

from pathlib import Path

from scl_framework.cli.commands.reproduce import add_reproduce_args, execute

ORDERS = "square,obstacle,hall"
METHODS = "cv,vanilla,ewc,coreset,scl,si+coreset"
SEEDS = 2


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="the paper's story on one order, in a few minutes on 2 cores")
    add_reproduce_args(parser, out="demo", command="demo")
    parser.set_defaults(func=run, quick=True)


def run(args) -> int:
    args.quick = True
    args.orders = args.orders or ORDERS
    args.methods = args.methods or METHODS
    args.seeds = args.seeds if args.seeds is not None else SEEDS
    data = execute(args)
    if not data.get("report_only") and data.get("story"):
        print()
        print((Path(args.out) / "story.md").read_text())
        print(f"the square curve: {args.out}/square_curve.png")
    return 0
