"""``scl bench``: the speed ratios of docs/cli-contract.md, measured side by side."""
from __future__ import annotations

import json
import sys

from scl_framework.cli.commands._common import write_json


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="speed ratios measured side by side in one process")
    parser.add_argument("--quick", action="store_true", help="fewer steps and repetitions (1-2 min on an idle 2-core machine)")
    parser.add_argument("--json", dest="json_out", help="write the ratios as JSON here")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.experiments.bench import run_bench

    result = run_bench(quick=args.quick)
    write_json(args.json_out, result)
    print(json.dumps(result, indent=2))
    if result["absolute"].get("avalanche_note"):
        print(f"note: no Avalanche side by side: {result['absolute']['avalanche_note']}", file=sys.stderr)
    if result.get("unstable"):
        print(f"note: not stable: {', '.join(result['unstable'])} varied by more than ±5 % across their repeats "
              f"(load average {result['machine'].get('load_average')}); read them as rough", file=sys.stderr)
    return 0
