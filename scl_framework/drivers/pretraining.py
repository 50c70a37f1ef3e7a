"""Pre-training a predictor on recorded ETH/UCY scenes, through the framework's own path.

Scenes -> frames (:mod:`scl_framework.sources.eth_ucy`) -> :class:`TaskAggregator`
with the predictor's feature extractors -> one set of examples -> the
:class:`Trainer` with the plugin manager's hooks (MLflow tracking, progress
bars), exactly as online adaptation runs; only the budget differs: epochs over
the whole set, one optimiser (AdamW) kept over all of them.

After every epoch the model is evaluated on the validation scenes (never a test
scene) and the whole state is written atomically to a *state file*, a session
checkpoint (:mod:`scl_framework.drivers.checkpoint`, driver ``pretrain``) of
every stateful part: model, optimiser, RNGs (the batch order), trainer step,
weight average, best epoch so far and per-epoch history. A run killed at any
point continues from its last finished epoch with ``resume=True`` and ends
where an uninterrupted run ends. The checkpoint shipped at the end is the epoch
with the lowest validation ADE (early stopping by model selection). The
scenes' examples and their augmented versions come from
:mod:`scl_framework.pipeline.scenes`, the weight average from
:mod:`scl_framework.learning.weight_average`.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import inspect
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import torch
from tensordict import TensorDict

from scl_framework.core import checkpoint_io, registry, schema
from scl_framework.core.config import TrainConfig
from scl_framework.core.errors import UserError
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.drivers import checkpoint as checkpoints
from scl_framework.drivers.checkpoint import Part, RngState, StatefulParts
from scl_framework.drivers.epoch_progress import EpochProgress
from scl_framework.features.grid import GridPatches
from scl_framework.features.grid_encoder import train_grid_encoder
from scl_framework.learning.metrics import LOSSES, displacement_errors, evaluate, model_device
from scl_framework.learning.trainer import Trainer, adam
from scl_framework.learning.weight_average import WeightAverage
from scl_framework.pipeline.scenes import augmented, backwards, mirrored, scaled, scene_examples
from scl_framework.sources.eth_ucy import scene_path

__all__ = ["PRETRAIN", "EpochProgress", "WeightAverage", "PretrainSpec", "PretrainResult", "EpochRecord",
           "pretrain", "run_pretraining", "fresh_predictor", "save_pretrained", "evaluate_scenes",
           "distance_from_cv", "pretrain_to_file", "pretrain_tracked", "scene_examples", "augmented", "backwards", "mirrored", "scaled"]

PRETRAIN = TrainConfig(steps=0, batch_size=20, lr=1e-3, weight_decay=5e-4, decoupled_weight_decay=True,
                       grad_clip=0.5, eval_every=0)
"""The authors' pre-training optimiser (weight decay 5e-4, clipping 0.5, batch 20) with the decay
decoupled (AdamW: coupled, it collapsed the network) and lr 1e-3 falling to 0 over the epochs
(docs/pretraining.md: both measured)."""

MODEL_KEY = "pretrain"
"""The model key of pre-training's state files (their fingerprint says which configuration)."""


def evaluate_scenes(model: torch.nn.Module, data_dir: str | Path, scenes: Sequence[str],
                    stride: int, precision: str = "fp32") -> tuple[EvalResult, dict[str, int]]:
    """ADE/FDE at 3 s of ``model`` on every window (every ``stride`` steps) of ``scenes``, on the
    model's device."""
    examples, counts = scene_examples(data_dir, scenes, model.feature_extractors(), stride)
    return evaluate(model, examples, precision=precision), counts


def distance_from_cv(model: torch.nn.Module, examples: TensorDict) -> float:
    """Mean displacement (m, over the horizon) between the model's and constant velocity's
    predicted paths at the last step of each window: 0 for a model that *is* CV."""
    examples = examples.to(model_device(model))
    with torch.inference_mode():
        pred = model(examples.exclude(schema.PRED)).get(schema.PRED_VEL)[:, -1]
    cv = examples.get(schema.OBS_VEL)[:, -1:].expand_as(pred)
    return float(displacement_errors(pred, cv)[0].mean())


@dataclass
class EpochRecord:
    """One finished epoch: its mean training loss, validation ADE/FDE (m; NaN without) and wall seconds."""

    epoch: int
    loss: float
    val_ade: float
    val_fde: float
    seconds: float


@dataclass
class PretrainResult:
    """What :func:`pretrain` did: the per-epoch history and the selected epoch."""

    history: list[EpochRecord] = field(default_factory=list)
    best_epoch: int = 0
    best_state: dict[str, torch.Tensor] | None = None
    steps: int = 0
    resumed_from: int = 0
    """Epochs already done in the state file this run continued (0: a fresh start)."""

    @property
    def best(self) -> EpochRecord | None:
        return next((r for r in self.history if r.epoch == self.best_epoch), None)


def pretrain(model: torch.nn.Module, examples: TensorDict, epochs: int, hooks, seed: int,
             config: TrainConfig = PRETRAIN, precision: str = "fp32",
             validation: TensorDict | None = None, state_path: str | Path | None = None,
             resume: bool = False, fingerprint: str = "", progress: "EpochProgress | None" = None,
             loss: str = "mse", schedule: str = "constant", average: WeightAverage | None = None
             ) -> PretrainResult:
    """``epochs`` passes over ``examples`` (shuffled batches, seeded) with the framework's trainer
    and one optimiser, on the model's device; after each epoch an evaluation on ``validation``
    (logged through ``scl_evaluation`` as ``val``) and, with ``state_path``, the state file.

    ``resume``: continue the state file at ``state_path`` (it must carry ``fingerprint``, the
    configuration's). The model ends with the weights of the best validation epoch (the last
    epoch without ``validation``). ``progress``: the :class:`EpochProgress` registered in
    ``hooks``, whose epoch losses go into the history (NaN without); ``loss``: a name in
    :data:`~scl_framework.learning.metrics.LOSSES`; ``schedule``: see :attr:`PretrainSpec.schedule`;
    ``average``: the :class:`WeightAverage` registered in ``hooks``: then every epoch is validated,
    and the checkpoint taken, with the averaged weights.
    """
    steps_per_epoch = math.ceil(len(examples) / config.batch_size)
    examples = examples.to(model_device(model))
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = adam(trainable, config)
    generator = torch.Generator().manual_seed(seed)
    trainer = Trainer(model, hooks, config, loss_fn=LOSSES[loss], generator=generator, precision=precision,
                      optimizer=optimizer)
    result = PretrainResult()
    parts = _parts(model, optimizer, generator, trainer, result, average)
    saved = checkpoints.read(state_path, "pretrain", MODEL_KEY, fingerprint,
                             another="pre-training configuration") if resume else None
    if saved is not None:
        parts.load_state_dict(saved["parts"], state_path)
        result.steps, result.resumed_from = trainer.step, len(result.history)
    for epoch in range(len(result.history), epochs):
        started = time.perf_counter()
        if schedule == "cosine":
            for group in optimizer.param_groups:
                group["lr"] = config.lr * 0.5 * (1 + math.cos(math.pi * epoch / epochs))
        info = TaskInfo(index=0, name="eth_ucy", n_tasks=1, steps=steps_per_epoch)
        sets = {"val": validation} if validation is not None else None
        results = trainer.adapt(info, examples, sets if average is None else None)
        with average.applied() if average is not None else contextlib.nullcontext(model):
            if average is not None and validation is not None:
                results = {"val": evaluate(model, validation, batch_size=config.eval_batch_size,
                                           precision=precision)}
                hooks.scl_evaluation(task=info, step=trainer.step, results=results)
            record = EpochRecord(epoch + 1, progress.last_loss if progress else math.nan, math.nan, math.nan,
                                 time.perf_counter() - started)
            if "val" in results:
                record.val_ade, record.val_fde = float(results["val"].ade.mean()), float(results["val"].fde.mean())
            result.history.append(record)
            if validation is None or result.best is None or record.val_ade < result.best.val_ade:
                result.best_epoch = record.epoch
                result.best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        result.steps = trainer.step
        if state_path is not None:
            hooks.scl_before_checkpoint(path=Path(state_path))
            checkpoints.write(state_path, "pretrain", MODEL_KEY, fingerprint, parts, len(result.history), {})
    if result.best_state is not None:
        model.load_state_dict(result.best_state)
    return result


def _parts(model, optimizer, generator, trainer, result: PretrainResult, average: WeightAverage | None
           ) -> StatefulParts:
    """Every stateful part of a pre-training run, as its state file holds them."""
    parts = StatefulParts()
    parts.register("model", model)
    parts.register("optimizer", optimizer)
    parts.register("rng", RngState(generator))
    parts.register("trainer", Part(lambda: {"step": trainer.step}, lambda s: setattr(trainer, "step", s["step"])))
    parts.register("history", Part(
        lambda: {"history": [vars(r) for r in result.history], "best_epoch": result.best_epoch,
                 "best_state": result.best_state},
        lambda s: (setattr(result, "history", [EpochRecord(**r) for r in s["history"]]),
                   setattr(result, "best_epoch", s["best_epoch"]), setattr(result, "best_state", s["best_state"]))))
    if average is not None:
        parts.register("average", average)
    return parts


@dataclass(frozen=True)
class PretrainSpec:
    """What one pre-training run learns: the predictor, the scenes and the budget (docs/pretraining.md)."""

    predictor: str
    data: str
    scenes: tuple[str, ...]
    val_scenes: tuple[str, ...]
    epochs: int
    seed: int = 0
    stride: int = 5
    mirror: bool = True
    val_stride: int = 5
    encoder_steps: int = 300
    loss: str = "ade"
    """``ade`` (:func:`~scl_framework.learning.metrics.displacement_loss`) or ``mse`` (the paper's)."""
    schedule: str = "cosine"
    """``cosine``: the learning rate falls from ``train.lr`` to 0 over ``epochs`` (one value per
    epoch); ``constant``."""
    train: TrainConfig = PRETRAIN
    scales: tuple[float, ...] = ()
    """Also every training scene scaled by these factors (:func:`scaled`): walkers faster and slower
    than the training scenes' (ETH's walk 2.5x as fast as UNIV's)."""
    reverse: bool = False
    """Also every training scene (and its augmented versions) played backwards (:func:`backwards`)."""
    average: float = 0.0
    """Decay of the :class:`WeightAverage` that is validated and shipped (0: the last weights)."""
    options: tuple[tuple[str, Any], ...] = ()
    """The predictor's constructor options, as (name, value) pairs (e.g. ``(("social_scale", 0.25),)``)."""

    def flat(self) -> dict[str, Any]:
        """The spec as flat parameters (MLflow, the state file's fingerprint)."""
        out = {k: (",".join(map(str, v)) if isinstance(v, tuple) else v) for k, v in vars(self).items()
               if k not in ("train", "options")}
        out.update({f"options.{k}": v for k, v in self.options})
        out.update({f"train.{k}": v for k, v in vars(self.train).items() if k != "steps"})
        return out

    def fingerprint(self) -> str:
        """What a state file must match to be continued: everything but the number of epochs (which
        a cosine schedule depends on: then that too), with the scenes' contents in place of the data
        folder's path (the same files copied or mounted elsewhere continue)."""
        content = {k: v for k, v in self.flat().items() if k != "epochs" or self.schedule != "constant"}
        content["data"] = {scene: hashlib.sha256(scene_path(self.data, scene).read_bytes()).hexdigest()
                           for scene in sorted({*self.scenes, *self.val_scenes})}
        return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()[:16]


def fresh_predictor(name: str, seed: int = 0, encoder_steps: int = 300, options: dict[str, Any] | None = None
                    ) -> tuple[torch.nn.Module, float | None]:
    """A randomly initialised registered predictor (seeded; ``options`` for its constructor); one whose
    constructor takes a grid ``encoder`` gets a freshly trained frozen one (returns its loss, else None)."""
    factory = registry.get("predictors", name)
    parameters = inspect.signature(factory).parameters
    options = {**({"checkpoint": None} if "checkpoint" in parameters else {}), **(options or {})}
    encoder_loss = None
    if "encoder" in parameters:
        options["encoder"], encoder_loss = train_grid_encoder(GridPatches(), steps=encoder_steps, seed=seed)
    torch.manual_seed(seed)
    model = registry.construct("predictors", name, factory, options)
    if not any(p.requires_grad for p in model.parameters()) or not callable(getattr(model, "save", None)):
        raise UserError(f"predictor '{name}' has nothing to pre-train (no trainable parameters or no save())")
    return model, encoder_loss


def run_pretraining(spec: PretrainSpec, hooks, device: torch.device | str = "cpu", precision: str = "fp32",
                    state_path: str | Path | None = None, resume: bool = False,
                    progress: "EpochProgress | None" = None, average: WeightAverage | None = None
                    ) -> tuple[torch.nn.Module, PretrainResult, dict]:
    """Build, feed and train ``spec``'s predictor; returns the model (best validation epoch), the
    outcome and a summary of the data (counts, sizes). ``progress`` and ``average`` (a
    :class:`WeightAverage` of decay ``spec.average``) must be registered in ``hooks``."""
    if bool(spec.average) != (average is not None) or (average is not None and average.decay != spec.average):
        raise ValueError("run_pretraining: pass a WeightAverage of decay spec.average, registered in hooks")
    model, encoder_loss = fresh_predictor(spec.predictor, spec.seed, spec.encoder_steps, dict(spec.options))
    model = model.to(device)
    if average is not None:
        average.attach(model)
    extractors = model.feature_extractors()
    examples, counts = scene_examples(spec.data, spec.scenes, extractors, spec.stride, mirror=spec.mirror,
                                      scales=spec.scales, reverse=spec.reverse)
    validation, val_counts = (scene_examples(spec.data, spec.val_scenes, extractors, spec.val_stride)
                              if spec.val_scenes else (None, {}))
    print(f"{spec.predictor}: {len(examples)} training examples ({counts}), "
          f"{len(validation) if validation is not None else 0} validation ({val_counts})", file=sys.stderr)
    outcome = pretrain(model, examples, spec.epochs, hooks, spec.seed, spec.train, precision,
                       validation=validation, state_path=state_path, resume=resume,
                       fingerprint=spec.fingerprint(), progress=progress, loss=spec.loss,
                       schedule=spec.schedule, average=average)
    data = {"n_train": len(examples), "train_counts": counts, "val_counts": val_counts,
            "n_val": len(validation) if validation is not None else 0, "encoder_loss": encoder_loss,
            "val_cv_distance_m": distance_from_cv(model, validation) if validation is not None else None}
    return model, outcome, data


def pretrain_tracked(spec: PretrainSpec, plugins: Sequence[Any], plugin_options: dict | None,
                     device: torch.device | str, state: Path, resume: bool, run_name: str,
                     tags: dict[str, str]) -> tuple[torch.nn.Module, PretrainResult]:
    """One protocol fold's pre-training as one tracked run (``scl_run_start`` ... ``scl_run_end``),
    with its own epoch progress and weight average; ``resume`` continues ``state`` if it exists.
    Without the run, a tracker would get the epochs' metrics with no record to put them in."""
    from scl_framework.drivers.session import plugin_hooks
    from scl_framework.drivers.tracked import TrackedRun

    progress = EpochProgress(spec.epochs)
    average = WeightAverage(spec.average) if spec.average else None
    run = TrackedRun(plugin_hooks([*plugins, progress, *([average] if average else [])], plugin_options))
    run.start(spec.flat(), run_name, tags=tags)
    with run.failing():
        model, outcome, data = run_pretraining(spec, run.hooks, device, state_path=state,
                                               resume=resume and state.is_file(), progress=progress, average=average)
        progress.close()
        best = outcome.best
        run.end({**spec.flat(), "steps": outcome.steps, "best_epoch": outcome.best_epoch, "n_train": data["n_train"],
                 "val": best and {"ade": best.val_ade, "fde": best.val_fde}})
    return model, outcome


def save_pretrained(model: torch.nn.Module, path: str | Path, **meta: Any) -> Path:
    """Write ``model``'s checkpoint (its own ``save``), unless it is a dead network."""
    dead = checkpoint_io.dead_share(model.state_dict())
    if dead > checkpoint_io.DEAD_LIMIT:
        raise UserError(f"{path}: not written: {dead:.0%} of the trained parameters are zero or subnormal "
                        "(a dead network; see docs/pretraining.md)")
    return model.to("cpu").save(path, **meta)


def pretrain_to_file(spec: PretrainSpec, plugins: Sequence[Any], out: str | Path, state: Path, resume: bool,
                     test_scenes: Sequence[str], test_stride: int, device: torch.device, precision: str,
                     config: dict[str, Any]) -> tuple[dict[str, Any], EvalResult | None]:
    """One tracked pre-training run, start to end: ``spec`` trained (continuing ``state`` with
    ``resume``), its best epoch saved to ``out`` and evaluated on ``test_scenes``; ``plugins``: the
    command's (configured) plugins, which record it as one run (``config``: its parameters). Returns
    the summary (the ``--json`` of ``scl pretrain``) and the test result."""
    from scl_framework.drivers.tracked import TrackedRun
    from scl_framework.learning.factories import plugin_manager

    started = time.perf_counter()
    done = checkpoint_io.load(state).get("tasks_learned", 0) if resume else 0  # epochs
    progress = EpochProgress(spec.epochs, done=min(done, spec.epochs))
    average = WeightAverage(spec.average) if spec.average else None
    hooks = plugin_manager([*plugins, progress, *([average] if average else [])]).hook
    run = TrackedRun(hooks)
    run.start(config, f"pretrain {spec.predictor} e{spec.epochs} s{spec.seed}",
              tags={"command": "pretrain", "predictor": spec.predictor, "seed": str(spec.seed)})
    with run.failing():
        model, outcome, data = run_pretraining(spec, hooks, device, precision, state, resume, progress, average)
        progress.close()
        result, test_counts = (evaluate_scenes(model, spec.data, test_scenes, test_stride, precision)
                               if test_scenes else (None, {}))
        if result is not None:
            hooks.scl_evaluation(task=TaskInfo(0, "eth_ucy"), step=outcome.steps, results={"test": result})
        # this sitting's epochs; the median, as the first also waits for the tracking store
        epoch_s = sorted(r.seconds for r in outcome.history[outcome.resumed_from:])
        median_epoch_s = epoch_s[len(epoch_s) // 2] if epoch_s else None
        summary = {**spec.flat(), "steps": outcome.steps, **data,
                   "best_epoch": outcome.best_epoch, "resumed_from_epoch": outcome.resumed_from,
                   "history": [dataclasses.asdict(r) for r in outcome.history],
                   "epoch_s": median_epoch_s,
                   "step_s": median_epoch_s and median_epoch_s / -(-data["n_train"] // spec.train.batch_size),
                   "dead_share": checkpoint_io.dead_share(model.state_dict()),
                   "val": outcome.best and {"ade": outcome.best.val_ade, "fde": outcome.best.val_fde},
                   "test": result and result.summary(), "test_counts": test_counts, "out": str(out), **run.info}
        save_pretrained(model, out, **{k: v for k, v in summary.items() if isinstance(v, (int, float, str))})
        return run.end({**summary, "wall_s": time.perf_counter() - started}), result
