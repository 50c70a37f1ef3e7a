"""``scl list``: what is registered through entry points, and every strategy's options."""
from __future__ import annotations

import json

from scl_framework.core import registry


def register(subparsers) -> None:
    parser = subparsers.add_parser("list", help="registered strategies, predictors, environments and plugins")
    parser.add_argument("--json", action="store_true", help="print JSON (with strategy_options)")
    parser.add_argument("--strategies", action="store_true",
                        help="every strategy with its options, their defaults and one line of description")
    parser.set_defaults(func=run)


def strategy_lines(described: dict) -> list[str]:
    """``name  summary`` then ``    option = default`` per option, for every strategy."""
    lines = []
    for name, about in described.items():
        lines.append(f"{name:<12}{about['summary']}")
        lines.extend(f"    {option} = {json.dumps(default)}" for option, default in about["options"].items())
    return lines


def run(args) -> int:
    from scl_framework.learning.strategy_options import describe

    found: dict = {kind: registry.names(kind) for kind in registry.GROUPS}
    if args.json:
        print(json.dumps({**found, "strategy_options": describe()}))
    elif args.strategies:
        print("\n".join(strategy_lines(describe())))
    else:
        for kind, names in found.items():
            print(f"{kind + ':':<14}{', '.join(names) or '-'}")
    return 0
