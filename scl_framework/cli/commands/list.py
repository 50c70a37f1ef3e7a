"""``scl list``: what is registered through entry points."""
from __future__ import annotations

import json

from scl_framework.core import registry


def register(subparsers) -> None:
    parser = subparsers.add_parser("list", help="registered strategies, predictors, environments and plugins")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.set_defaults(func=run)


def run(args) -> int:
    found = {kind: registry.names(kind) for kind in registry.GROUPS}
    if args.json:
        print(json.dumps(found))
    else:
        for kind, names in found.items():
            print(f"{kind + ':':<14}{', '.join(names) or '-'}")
    return 0
