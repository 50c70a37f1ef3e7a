"""``scl run``: one continual-learning sequence over simulated environments."""
from __future__ import annotations

from scl_framework.cli.commands._common import add_plugin_options, plugin_options, print_run_summary, split_names, write_json
from scl_framework.core.config import BUDGETS, EVAL_SETS, PRECISIONS, RunConfig


def add_compute_args(parser) -> None:
    """``--device`` and ``--precision``: where and in what precision the model computes."""
    parser.add_argument("--device", help="torch device: cpu, cuda, cuda:N or mps (default cpu)")
    parser.add_argument("--precision", choices=PRECISIONS,
                        help="fp32 (default), or bf16 autocast of the forward passes where the device "
                             "computes bf16 natively (CPUs: AVX-512-BF16 or AMX)")


def add_eval_args(parser) -> None:
    """The evaluation schedule (``TrainConfig.eval_every`` / ``eval_sets``) over the budget's."""
    parser.add_argument("--eval-every", type=int, help="evaluate every N optimiser steps during a task "
                        "(0: only after each task; default: the budget's)")
    parser.add_argument("--eval-sets", choices=EVAL_SETS, help="validation sets evaluated during a task: "
                        "all (default), seen (learned so far and current) or current; after a task, all")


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
    parser.add_argument("--predictor", help="predictor name (see `scl list`; default lstm_grid)")
    parser.add_argument("--strategy", help="strategy name or +-joined combination, e.g. si+coreset")
    parser.add_argument("--tasks", help="comma-separated environment names, e.g. square,obstacle,hall")
    parser.add_argument("--agents", type=int, help="pedestrians per environment (default: each environment's)")
    parser.add_argument("--seed", type=int, help="seed of data and training (default 0)")
    parser.add_argument("--budget", choices=sorted(BUDGETS), help="training budget (default quick)")
    parser.add_argument("--config", help="TOML or JSON file with RunConfig fields")
    parser.add_argument("--json", dest="json_out", help="write the run result JSON here")
    add_compute_args(parser)
    add_eval_args(parser)
    add_plugin_options(parser, "run")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.core import numerics
    from scl_framework.drivers.sequence import run_sequence

    config = RunConfig.resolve(
        args.config, predictor=args.predictor, strategy=args.strategy, tasks=split_names(args.tasks),
        agents=args.agents, seed=args.seed, budget=args.budget, device=args.device, precision=args.precision,
        train={"eval_every": args.eval_every, "eval_sets": args.eval_sets},
    )
    numerics.prepare(config.device, config.precision)  # before anything computes; one-line errors
    outcome = run_sequence(config, plugin_options=plugin_options(args))
    write_json(args.json_out, outcome.result)
    print_run_summary(outcome.result, outcome.report, compute_line(outcome.result))
    return 0
