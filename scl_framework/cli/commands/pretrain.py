"""``scl pretrain``: pre-train a learned predictor on ETH/UCY-format scenes and save its checkpoint.

Steps (all seeded by ``--seed``): train the grid autoencoder on random maps
and freeze its encoder (for predictors that take one); aggregate the training
scenes' examples (and their mirror images) with the model's feature
extractors; train epoch by epoch with the framework's trainer and hooks
(MLflow: the loss per step and the validation error per epoch; an epoch
progress bar), writing a resumable state file after every epoch; keep the
epoch with the lowest validation ADE; refuse to save a dead network; save the
checkpoint and evaluate it on the test scenes. The validation scene is never a
test scene. Defaults: docs/pretraining.md.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from scl_framework.cli.commands._common import EVAL_STRIDE, parse_options, parse_scales, split_names, write_json
from scl_framework.cli.options import add_compute_args, add_plugin_options, command_plugins
from scl_framework.sources.eth_ucy import DATA_DIR, PRETRAIN_SCENES, TEST_SCENES, VALIDATION_SCENES

DEFAULT_STRIDE = 5
DEFAULT_VAL_STRIDE = 5


def register(subparsers) -> None:
    parser = subparsers.add_parser("pretrain", help="pre-train a learned predictor on ETH/UCY-format scenes")
    parser.add_argument("--predictor", default="lstm_grid", help="registered predictor to train (default lstm_grid)")
    parser.add_argument("--data", default=str(DATA_DIR), help="folder of <scene>.txt files (default: the shipped copy)")
    parser.add_argument("--epochs", type=int, required=True, help="passes over the training examples")
    parser.add_argument("--out", required=True, help="checkpoint file to write (.pt)")
    parser.add_argument("--json", dest="json_out", help="write a JSON summary here")
    parser.add_argument("--seed", type=int, default=0, help="seed of the encoder, initialisation and batches")
    parser.add_argument("--scenes", default=",".join(PRETRAIN_SCENES),
                        help="training scenes (file names without .txt; default %(default)s)")
    parser.add_argument("--val-scenes", default=",".join(VALIDATION_SCENES),
                        help="validation scenes: model selection per epoch (default %(default)s; never a test scene)")
    parser.add_argument("--test-scenes", default=",".join(TEST_SCENES),
                        help="scenes evaluated after training ('' for none: recipe experiments see validation only)")
    parser.add_argument("--stride", type=int, default=DEFAULT_STRIDE,
                        help=f"steps between two training windows of a pedestrian (default {DEFAULT_STRIDE})")
    parser.add_argument("--no-mirror", dest="mirror", action="store_false",
                        help="do not add the mirror image of every training scene")
    parser.add_argument("--scales", default="", help="also every training scene with positions and velocities "
                        "scaled by these factors, e.g. 0.75,1.33 (faster and slower walkers)")
    parser.add_argument("--reverse", action="store_true", help="also every training scene played backwards in time")
    parser.add_argument("--average", type=float, default=0.0,
                        help="validate and ship an exponential moving average of the weights with this decay "
                             "per step, e.g. 0.999 (default 0: the weights themselves)")
    parser.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                        help="a constructor option of the predictor (JSON value), e.g. social_scale=0.25; repeatable")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's; 1 is much faster "
                        "on a machine shared with other jobs)")
    parser.add_argument("--lr", type=float, help="learning rate (default scl_framework.drivers.pretraining.PRETRAIN)")
    parser.add_argument("--weight-decay", type=float,
                        help="AdamW decoupled weight decay (default scl_framework.drivers.pretraining.PRETRAIN)")
    parser.add_argument("--loss", choices=("ade", "mse"), default="ade",
                        help="ade: mean displacement error (default); mse: squared velocity error (the paper's)")
    parser.add_argument("--schedule", choices=("cosine", "constant"), default="cosine",
                        help="learning rate per epoch: cosine from --lr to 0 over the epochs (default), or constant")
    parser.add_argument("--encoder-steps", type=int, default=300, help="grid autoencoder training steps")
    parser.add_argument("--resume", action="store_true",
                        help="continue the state file of an interrupted run of the same configuration")
    parser.add_argument("--state", help="state file written after every epoch (default: OUT with .state.pt)")
    add_compute_args(parser)
    add_plugin_options(parser, "pretrain")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.core.numerics import subnormals_flushed

    with subnormals_flushed():  # a subnormal weight is a slow path on x86
        return _run(args)


def _run(args) -> int:
    import torch

    from scl_framework.core import numerics
    from scl_framework.core.errors import UserError
    from scl_framework.drivers.pretraining import PRETRAIN, PretrainSpec, TrackedSpec, pretrain_to_file

    if args.epochs < 0 or args.stride < 1:
        raise UserError("--epochs must be >= 0 and --stride >= 1")
    if not 0 <= args.average < 1:
        raise UserError(f"--average must be in [0, 1), got {args.average}")
    device, precision = numerics.prepare(args.device, args.precision)
    test_scenes = split_names(args.test_scenes)
    train = dataclasses.replace(PRETRAIN, **{k: v for k, v in (("lr", args.lr), ("weight_decay", args.weight_decay))
                                             if v is not None})
    spec = PretrainSpec(args.predictor, str(args.data), tuple(split_names(args.scenes)),
                        tuple(split_names(args.val_scenes)), args.epochs, args.seed, args.stride, args.mirror,
                        DEFAULT_VAL_STRIDE, args.encoder_steps, args.loss, args.schedule, train,
                        parse_scales(args.scales), args.reverse, args.average, parse_options(args.option))
    overlap = sorted(set(test_scenes) & (set(spec.scenes) | set(spec.val_scenes)))
    if overlap:
        raise UserError(f"scene(s) {', '.join(overlap)} are test scenes: they cannot be trained or validated on")
    if args.threads:
        torch.set_num_threads(args.threads)
    state = Path(args.state) if args.state else Path(args.out).with_suffix(".state.pt")
    resuming = args.resume and state.is_file()
    if args.resume and not resuming:
        print(f"no state file {state}: starting from the first epoch", file=sys.stderr)
    plugins = command_plugins(args, {"own_progress": True})  # one bar over the epochs: EpochProgress
    config = {"command": "pretrain", **spec.flat(), "data": "shipped" if args.data == str(DATA_DIR) else args.data,
              "threads": torch.get_num_threads(), "device": str(device), "precision": precision}
    where = TrackedSpec(plugins, tags={"command": "pretrain", "predictor": spec.predictor, "seed": str(spec.seed)},
                        checkpoint=state, resume=resuming, device=device, precision=precision, config=config)
    summary, result = pretrain_to_file(spec, where, args.out, test_scenes, EVAL_STRIDE)
    write_json(args.json_out, summary)
    test = (f"test ADE {result.summary()['ade']:.3f} m FDE {result.summary()['fde']:.3f} m on {result.n} windows"
            if result is not None else "no test scenes")
    print(f"saved {args.out}: epoch {summary['best_epoch']} of {len(summary['history'])} (best validation ADE), "
          f"{summary['steps']} steps on {summary['n_train']} examples ({summary['n_val']} validation); {test}; {summary['dead_share']:.1%} of the parameters zero or subnormal")
    return 0
