"""``scl pretrain``: pre-train ``lstm_grid`` on ETH/UCY-format scenes and save the checkpoint.

Steps (all seeded by ``--seed``): train the grid autoencoder on random maps
and freeze its encoder; aggregate the training scenes' examples with the
model's feature extractors; train with the framework's trainer and hooks
(MLflow tracking, an epoch progress bar); save the checkpoint; evaluate on the
test scenes. Defaults are the seed paper's split and the authors' optimiser.
"""
from __future__ import annotations

import dataclasses
import sys
import time

from scl_framework.cli.commands._common import add_plugin_options, plugin_options, split_names, write_json
from scl_framework.cli.commands.evaluate import DEFAULT_STRIDE as EVAL_STRIDE
from scl_framework.cli.commands.run import add_compute_args
from scl_framework.sources.eth_ucy import DATA_DIR, TEST_SCENES, TRAIN_SCENES

DEFAULT_STRIDE = 10


def register(subparsers) -> None:
    parser = subparsers.add_parser("pretrain", help="pre-train lstm_grid on ETH/UCY-format scenes")
    parser.add_argument("--data", default=str(DATA_DIR), help="folder of <scene>.txt files (default: the shipped copy)")
    parser.add_argument("--epochs", type=int, required=True, help="passes over the training examples")
    parser.add_argument("--out", required=True, help="checkpoint file to write (.pt)")
    parser.add_argument("--json", dest="json_out", help="write a JSON summary here")
    parser.add_argument("--seed", type=int, default=0, help="seed of the encoder, initialisation and batches")
    parser.add_argument("--scenes", default=",".join(TRAIN_SCENES), help="training scenes (file names without .txt)")
    parser.add_argument("--test-scenes", default=",".join(TEST_SCENES), help="scenes evaluated after training")
    parser.add_argument("--stride", type=int, default=DEFAULT_STRIDE,
                        help=f"steps between two training windows of a pedestrian (default {DEFAULT_STRIDE})")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's; 1 is much faster "
                        "on a machine shared with other jobs)")
    parser.add_argument("--weight-decay", type=float,
                        help="Adam L2 weight decay (default: the authors' 5e-4, scl_framework.drivers.pretraining.PRETRAIN)")
    parser.add_argument("--encoder-steps", type=int, default=300, help="grid autoencoder training steps")
    add_compute_args(parser)
    add_plugin_options(parser, "pretrain")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.core.numerics import subnormals_flushed

    with subnormals_flushed():  # weights that decay towards zero would become subnormal: a slow path on x86
        return _run(args)


def _run(args) -> int:
    import torch

    from scl_framework.core import numerics, registry
    from scl_framework.drivers.session import TrackedRun, plugin_hooks
    from scl_framework.learning import factories as build
    from scl_framework.core.errors import UserError
    from scl_framework.features.grid import GridPatches
    from scl_framework.features.grid_encoder import train_grid_encoder
    from scl_framework.drivers.pretraining import PRETRAIN, EpochProgress, evaluate_scenes, pretrain, scene_examples
    from scl_framework.predictors.lstm_grid import LSTMGrid
    from scl_framework.core.types import TaskInfo

    if args.weight_decay is None:
        args.weight_decay = PRETRAIN.weight_decay
    if args.epochs < 0 or args.stride < 1:
        raise UserError("--epochs must be >= 0 and --stride >= 1")
    device, precision = numerics.prepare(args.device, args.precision)
    scenes, test_scenes = split_names(args.scenes), split_names(args.test_scenes)
    if args.threads:
        torch.set_num_threads(args.threads)
    started = time.perf_counter()
    torch.manual_seed(args.seed)
    encoder, encoder_loss = train_grid_encoder(GridPatches(), steps=args.encoder_steps, seed=args.seed)
    model = LSTMGrid(checkpoint=None, encoder=encoder).to(device)
    examples, counts = scene_examples(args.data, scenes, model.feature_extractors(), args.stride)
    print(f"{len(examples)} training examples ({counts}); grid encoder loss {encoder_loss:.4f}", file=sys.stderr)

    train_config = dataclasses.replace(PRETRAIN, weight_decay=args.weight_decay)
    config = {"command": "pretrain", "predictor": "lstm_grid", "seed": args.seed, "epochs": args.epochs,
              "stride": args.stride, "scenes": ",".join(scenes), "test_scenes": ",".join(test_scenes),
              "encoder_steps": args.encoder_steps, "threads": torch.get_num_threads(),
              "device": str(device), "precision": precision,
              "data": "shipped" if args.data == str(DATA_DIR) else args.data, "n_train": len(examples),
              **{f"train.{k}": v for k, v in vars(train_config).items() if k != "steps"}}
    # the per-task bars of a progress plugin would show one bar for all epochs: EpochProgress instead
    plugins = build.build_plugins([name for name in registry.names("plugins") if name != "progress"])
    hooks = plugin_hooks([*plugins, EpochProgress(args.epochs)], plugin_options(args))
    run = TrackedRun(hooks)
    run.start(config, f"pretrain lstm_grid e{args.epochs} s{args.seed}",
              tags={"command": "pretrain", "predictor": "lstm_grid", "seed": str(args.seed)})
    with run.failing():
        train_started = time.perf_counter()
        trainer = pretrain(model, examples, args.epochs, hooks, args.seed, train_config, precision)
        train_s = time.perf_counter() - train_started

        result, test_counts = evaluate_scenes(model, args.data, test_scenes, EVAL_STRIDE, precision)
        hooks.scl_evaluation(task=TaskInfo(0, "eth_ucy"), step=trainer.step, results={"test": result})
        summary = {"epochs": args.epochs, "steps": trainer.step, "seed": args.seed, "stride": args.stride,
                   "weight_decay": args.weight_decay,
                   "n_train": len(examples), "train_counts": counts, "train_s": train_s,
                   "step_s": train_s / max(1, trainer.step), "wall_s": time.perf_counter() - started,
                   "encoder_loss": encoder_loss, "test": result.summary(), "test_counts": test_counts,
                   "out": args.out, **run.info}
        model.to("cpu").save(args.out, **{k: v for k, v in summary.items() if isinstance(v, (int, float, str))})
        summary = run.end(summary)
    write_json(args.json_out, summary)
    print(f"saved {args.out}: {trainer.step} steps in {train_s:.0f} s; test ADE {result.summary()['ade']:.3f} m "
          f"FDE {result.summary()['fde']:.3f} m on {result.n} windows")
    return 0
