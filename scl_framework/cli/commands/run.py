"""``scl run``: one continual-learning sequence over simulated environments."""
from __future__ import annotations

from scl_framework.cli.commands._common import print_run_summary, split_names, write_json
from scl_framework.cli.options import (add_compute_args, add_eval_args, add_json_arg, add_learner_args,
                                       add_plugin_options, command_plugins)
from scl_framework.core.config import RunConfig


def compute_line(result: dict) -> str:
    """How long training and evaluation took (``timing``), in one line."""
    timing = result.get("timing", {})
    train_s, eval_s = timing.get("train_s"), timing.get("eval_s")
    if train_s is None or eval_s is None:
        return ""
    ratio = f" (evaluation / training {eval_s / train_s:.3f})" if train_s > 0 else ""
    return f"training {train_s:.1f} s, evaluation {eval_s:.1f} s{ratio}"


def register(subparsers) -> None:
    parser = subparsers.add_parser("run", help="one continual-learning sequence over simulated environments")
    add_learner_args(parser, seed_help="seed of data and training (default 0)",
                     predictor_help="predictor name (see `scl list`; default lstm_grid)")
    parser.add_argument("--tasks", help="comma-separated environment names, e.g. square,obstacle,hall")
    parser.add_argument("--agents", type=int, help="pedestrians per environment (default: each environment's)")
    add_json_arg(parser)
    add_compute_args(parser)
    add_eval_args(parser)
    add_plugin_options(parser, "run")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.core import numerics
    from scl_framework.drivers.sequence import SessionSpec, run_sequence

    config = RunConfig.resolve(
        args.config, predictor=args.predictor, strategy=args.strategy, tasks=split_names(args.tasks),
        agents=args.agents, seed=args.seed, budget=args.budget, device=args.device, precision=args.precision,
        train={"eval_every": args.eval_every, "eval_sets": args.eval_sets},
    )
    numerics.prepare(config.device, config.precision)  # before anything computes; one-line errors
    outcome = run_sequence(config, spec=SessionSpec(plugins=command_plugins(args)))
    write_json(args.json_out, outcome.result)
    print_run_summary(outcome.result, outcome.report, compute_line(outcome.result))
    return 0
