"""``scl run``: one continual-learning sequence over simulated environments."""
from __future__ import annotations

from scl_framework.cli.commands._common import add_plugin_options, plugin_options, print_run_summary, split_names, write_json
from scl_framework.core.config import BUDGETS, RunConfig


def register(subparsers) -> None:
    parser = subparsers.add_parser("run", help="one continual-learning sequence over simulated environments")
    parser.add_argument("--predictor", help="predictor name (see `scl list`; default lstm_grid)")
    parser.add_argument("--strategy", help="strategy name or +-joined combination, e.g. si+coreset")
    parser.add_argument("--tasks", help="comma-separated environment names, e.g. square,obstacle,hall")
    parser.add_argument("--agents", type=int, help="pedestrians per environment (default: each environment's)")
    parser.add_argument("--seed", type=int, help="seed of data and training (default 0)")
    parser.add_argument("--budget", choices=sorted(BUDGETS), help="training budget (default quick)")
    parser.add_argument("--config", help="TOML or JSON file with RunConfig fields")
    parser.add_argument("--json", dest="json_out", help="write the run result JSON here")
    parser.add_argument("--device", help="torch device (default cpu)")
    add_plugin_options(parser, "run")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.drivers.sequence import run_sequence

    config = RunConfig.resolve(
        args.config, predictor=args.predictor, strategy=args.strategy, tasks=split_names(args.tasks),
        agents=args.agents, seed=args.seed, budget=args.budget, device=args.device,
    )
    outcome = run_sequence(config, plugin_options=plugin_options(args))
    write_json(args.json_out, outcome.result)
    print_run_summary(outcome.result, outcome.report)
    return 0
