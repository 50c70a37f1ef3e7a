"""``scl evaluate``: ADE/FDE at 3 s of a predictor on recorded ETH/UCY-format scenes.

Every window of ``t_tbptt + t_pred`` steps (one every ``--stride`` steps of a
track) is an example; the prediction made at its last observed step, after
15 steps of history, is compared with the next 15 true steps (3 s). Mean and
standard deviation are over these windows.

``--protocol loo`` runs the leave-one-scene-out benchmark instead
(:mod:`scl_framework.experiments.loo`): it pre-trains every learned predictor of
``--predictors`` once per fold and writes ``loo.md`` / ``loo.json`` to ``--out``. ``--protocol eth-ucy`` runs the field's standard
benchmark (:mod:`scl_framework.experiments.eth_ucy_protocol`: 8 observed / 12 predicted
positions at 0.4 s, five folds, ``--samples K`` for best-of-K) and writes ``eth_ucy.md`` /
``eth_ucy.json``. Both protocols pre-train with the shipped recipe of each learned predictor,
which ``scl pretrain``'s recipe options given here replace (:mod:`scl_framework.experiments.recipe`).
"""
from __future__ import annotations

from pathlib import Path

from scl_framework.cli.commands._common import EVAL_STRIDE, parse_options, parse_scales, split_names, write_json
from scl_framework.cli.options import add_compute_args, add_plugin_options, command_plugins
from scl_framework.sources.eth_ucy import DATA_DIR


def register(subparsers) -> None:
    parser = subparsers.add_parser("evaluate", help="ADE/FDE of a predictor on ETH/UCY-format scenes")
    parser.add_argument("--predictor", help="predictor name (see `scl list`)")
    parser.add_argument("--checkpoint", help="checkpoint file (default: the predictor's shipped one)")
    parser.add_argument("--data", default=str(DATA_DIR), help="folder of <scene>.txt files (default: the shipped "
                        "ETH/UCY copy)")
    parser.add_argument("--scenes", help="comma-separated scene names, e.g. biwi_eth,students003")
    loo = parser.add_argument_group("leave-one-scene-out (--protocol loo)")
    loo.add_argument("--protocol", choices=("scenes", "loo", "eth-ucy"), default="scenes",
                     help="scenes (default): one predictor on --scenes; loo: train on four ETH/UCY scenes, test on "
                     "the fifth, for each of the five (3 s at 0.2 s); eth-ucy: the field's standard benchmark "
                     "(8 observed / 12 predicted positions at 0.4 s)")
    loo.add_argument("--predictors", default="cv,lstm_grid", help="predictors compared (default %(default)s)")
    loo.add_argument("--samples", type=int, default=1, help="eth-ucy: K samples of a stochastic predictor, "
                     "minADE/minFDE (default 1; deterministic predictors always give one)")
    loo.add_argument("--windows", choices=("strict", "sequences"), default="strict",
                     help="eth-ucy: strict (every 20 consecutive annotations of a pedestrian, default) or "
                     "sequences (the Social-GAN loader's cut that the constant-velocity paper's code uses)")
    loo.add_argument("--shipped", action="store_true", help="eth-ucy: evaluate the learned predictors' shipped "
                     "checkpoints instead of pre-training one per fold (folds they saw are marked)")
    loo.add_argument("--epochs", type=int, help="pre-training epochs per fold (default: the shipped recipe's, else 6)")
    loo.add_argument("--train-stride", type=int, help="steps between two training windows (default: the recipe's)")
    loo.add_argument("--no-mirror", dest="mirror", action="store_const", const=False,
                     help="pre-train without the mirrored scenes")
    loo.add_argument("--scales", help="also every training scene scaled by these factors (as scl pretrain)")
    loo.add_argument("--reverse", action="store_const", const=True, help="also every training scene played backwards")
    loo.add_argument("--average", type=float, help="ship an exponential moving average of the weights with this "
                     "decay per step (as scl pretrain; default: the recipe's)")
    loo.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                     help="a constructor option of the learned predictors (JSON value); repeatable")
    loo.add_argument("--lr", type=float, help="pre-training learning rate (default: the recipe's)")
    loo.add_argument("--weight-decay", type=float, help="pre-training decoupled weight decay (default: the recipe's)")
    loo.add_argument("--loss", choices=("ade", "mse"), help="pre-training loss (default: the recipe's)")
    loo.add_argument("--schedule", choices=("cosine", "constant"), help="learning rate per epoch (default: the "
                     "recipe's)")
    loo.add_argument("--encoder-steps", type=int, default=300, help="grid autoencoder training steps")
    loo.add_argument("--out", help="folder for the table, rows and per-fold checkpoints (default: loo or eth-ucy)")
    loo.add_argument("--resume", action="store_true", help="continue the per-fold state files in --out")
    loo.add_argument("--folds", help="only these folds (default: ETH,HOTEL,UNIV,ZARA1,ZARA2)")
    parser.add_argument("--json", dest="json_out", help="write {ade, fde, ade_std, fde_std, n} here")
    parser.add_argument("--stride", type=int, default=EVAL_STRIDE,
                        help=f"steps between two evaluated windows of a pedestrian (default {EVAL_STRIDE})")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's; 1 is much faster "
                        "on a machine shared with other jobs)")
    add_compute_args(parser)
    add_plugin_options(parser, "evaluate")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.core.numerics import subnormals_flushed

    with subnormals_flushed():  # a weight that decayed to a subnormal float is a slow path on x86
        return _run(args)


def _run(args) -> int:
    from scl_framework.core import numerics
    from scl_framework.core.errors import UserError
    from scl_framework.drivers.pretraining import TrackedSpec, evaluate_tracked
    from scl_framework.learning import factories as build

    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    device, precision = numerics.prepare(args.device, args.precision)
    if args.protocol in ("loo", "eth-ucy"):
        args.out = args.out or args.protocol
    if args.protocol == "loo":
        return _run_loo(args, device)
    if args.protocol == "eth-ucy":
        return _run_eth_ucy(args, device)
    scenes = split_names(args.scenes or "")
    if not args.predictor or not scenes or args.stride < 1:
        raise UserError("--predictor and --scenes (at least one name) are needed, and --stride must be >= 1")
    options = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    predictor = build.build_predictor(args.predictor, options).to(device)
    config = {"command": "evaluate", "predictor": args.predictor, "checkpoint": args.checkpoint or "default",
              "data": args.data, "scenes": ",".join(scenes), "stride": args.stride, "device": str(device),
              "precision": precision}
    where = TrackedSpec(command_plugins(args), run_name=f"evaluate {args.predictor} {'-'.join(scenes)}",
                        tags={"command": "evaluate", "predictor": args.predictor}, device=device, precision=precision,
                        config=config)
    result, final = evaluate_tracked(predictor, args.data, scenes, args.stride, where)
    summary = result.summary()
    write_json(args.json_out, {**summary, "counts": final["counts"],
                               **{k: v for k, v in final.items() if k not in summary and k not in config}})
    print(f"{args.predictor} on {','.join(scenes)}: ADE {summary['ade']:.3f} m (std {summary['ade_std']:.3f}), "
          f"FDE {summary['fde']:.3f} m (std {summary['fde_std']:.3f}), n={summary['n']}")
    return 0


def _run_loo(args, device) -> int:
    from scl_framework.experiments.loo import FOLDS, run_loo

    predictors, spec = _protocol(args, device, FOLDS, split_names(args.folds or ""))
    rows = run_loo(predictors, args.data, spec, eval_stride=args.stride)
    write_json(args.json_out, rows)
    print((Path(args.out) / "loo.md").read_text(), end="")
    return 0


def _protocol(args, device, known_folds, folds: list[str]):
    """The protocol's predictors and :class:`~scl_framework.experiments.recipe.ProtocolSpec`, checked."""
    from scl_framework.core import registry
    from scl_framework.core.errors import UserError
    from scl_framework.experiments.recipe import ProtocolSpec

    predictors = split_names(args.predictors)
    unknown = [p for p in predictors if p not in registry.names("predictors")]
    bad = [f for f in folds if f not in known_folds]
    if unknown or bad or args.samples < 1 or (args.epochs is not None and args.epochs < 1):
        raise UserError(f"unknown predictor(s) {', '.join(unknown) or '-'} or fold(s) {', '.join(bad) or '-'} "
                        f"(folds: {', '.join(known_folds)}), or --samples / --epochs < 1")
    return predictors, ProtocolSpec(args.out, recipe_overrides(args), tuple(folds or known_folds), args.resume,
                                    encoder_steps=args.encoder_steps, device=device,
                                    plugins=command_plugins(args, {"own_progress": True}))  # each fold: its bar


def recipe_overrides(args) -> dict:
    """The ``scl pretrain`` recipe options given on the command line (the rest: the shipped recipe's)."""
    from scl_framework.core.errors import UserError

    given = {"epochs": args.epochs, "stride": args.train_stride, "mirror": args.mirror, "reverse": args.reverse,
             "average": args.average, "lr": args.lr, "weight_decay": args.weight_decay, "loss": args.loss,
             "schedule": args.schedule}
    recipe = {k: v for k, v in given.items() if v is not None}
    if args.average is not None and not 0 <= args.average < 1:
        raise UserError(f"--average must be in [0, 1), got {args.average}")
    if args.train_stride is not None and args.train_stride < 1:
        raise UserError(f"--train-stride must be >= 1, got {args.train_stride}")
    if args.scales is not None:
        recipe["scales"] = parse_scales(args.scales)
    if args.option:
        recipe["options"] = dict(parse_options(args.option))
    return recipe


def _run_eth_ucy(args, device) -> int:
    from scl_framework.experiments.eth_ucy_protocol import FOLDS, run_eth_ucy

    predictors, spec = _protocol(args, device, FOLDS, [f.lower() for f in split_names(args.folds or "")])
    result = run_eth_ucy(predictors, args.data, spec, args.samples, args.windows, args.shipped)
    write_json(args.json_out, result)
    print((Path(args.out) / "eth_ucy.md").read_text(), end="")
    return 0
