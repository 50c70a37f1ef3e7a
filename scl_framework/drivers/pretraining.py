"""Pre-training a predictor on recorded ETH/UCY scenes, through the framework's own path.

Scenes -> frames (:mod:`scl_framework.sources.eth_ucy`) -> :class:`TaskAggregator`
with the predictor's feature extractors -> one set of examples -> the
:class:`Trainer` with the plugin manager's hooks (MLflow tracking, progress
bars), exactly as online adaptation runs; only the budget differs: epochs over
the whole set, one optimiser (AdamW) kept over all of them. Each pre-training
(:func:`pretraining`) and each evaluation of recorded scenes (:func:`evaluate_tracked`)
is one run of the session's :class:`~scl_framework.drivers.session.Lifecycle`, whose
hooks are the command's plugins and the run's epoch bar and weight average.

After every epoch the model is evaluated on the validation scenes (never a test
scene) and the whole state is written atomically to a *state file*, a session
checkpoint (:mod:`scl_framework.drivers.checkpoint`, driver ``pretrain``) of
every stateful part: model, optimiser, RNGs (the batch order), trainer step,
weight average, best epoch so far and per-epoch history. A run killed at any
point continues from its last finished epoch (``resume``), continuing its tracked
record, and ends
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
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import torch
from tensordict import TensorDict

from scl_framework.core import checkpoint_io, registry, schema
from scl_framework.core.config import TrainConfig
from scl_framework.core.errors import UserError
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.drivers.checkpoint import Part, RngState, StatefulParts
from scl_framework.drivers.epoch_progress import EpochProgress
from scl_framework.drivers.session import Lifecycle, SessionSpec
from scl_framework.features.grid import GridPatches
from scl_framework.features.grid_encoder import train_grid_encoder
from scl_framework.learning.metrics import LOSSES, displacement_errors, evaluate, model_device
from scl_framework.learning.trainer import Trainer, adam
from scl_framework.learning.weight_average import WeightAverage
from scl_framework.pipeline.scenes import augmented, backwards, mirrored, scaled, scene_examples
from scl_framework.sources.eth_ucy import scene_path

__all__ = ["PRETRAIN", "EpochProgress", "WeightAverage", "PretrainSpec", "PretrainResult", "EpochRecord",
           "TrackedSpec", "Pretrained", "pretrain", "pretraining", "fresh_predictor", "save_pretrained",
           "evaluate_scenes", "evaluate_tracked", "distance_from_cv", "pretrain_to_file", "pretrain_tracked",
           "scene_examples", "augmented", "backwards", "mirrored", "scaled"]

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


def pretrain(model: torch.nn.Module, examples: TensorDict, spec: "PretrainSpec", session: Lifecycle,
             validation: TensorDict | None = None, progress: "EpochProgress | None" = None,
             average: WeightAverage | None = None) -> PretrainResult:
    """``spec.epochs`` passes over ``examples`` (shuffled batches, seeded by ``spec.seed``) with the
    framework's trainer and one optimiser, on the model's device; after each epoch an evaluation on
    ``validation`` (logged through ``scl_evaluation`` as ``val``) and the session's checkpoint (the
    state file), which a resumed session continues.

    The model ends with the weights of the best validation epoch (the last epoch without
    ``validation``). ``progress``: the :class:`EpochProgress` joined to ``session``, whose epoch
    losses go into the history (NaN without); ``average``: the :class:`WeightAverage` joined to
    ``session``: then every epoch is validated, and the checkpoint taken, with the averaged weights.
    """
    config, hooks, precision = spec.train, session.hooks, session.precision
    steps_per_epoch = math.ceil(len(examples) / config.batch_size)
    examples = examples.to(model_device(model))
    trainable = [p for p in model.parameters() if p.requires_grad]
    optimizer = adam(trainable, config)
    generator = torch.Generator().manual_seed(spec.seed)
    trainer = Trainer(model, hooks, config, loss_fn=LOSSES[spec.loss], generator=generator, precision=precision,
                      optimizer=optimizer)
    result = PretrainResult()
    _register_parts(session.parts, model, optimizer, generator, trainer, result, average)
    if session.restore() is not None:
        result.steps, result.resumed_from = trainer.step, len(result.history)
    for epoch in range(len(result.history), spec.epochs):
        started = time.perf_counter()
        if spec.schedule == "cosine":
            for group in optimizer.param_groups:
                group["lr"] = config.lr * 0.5 * (1 + math.cos(math.pi * epoch / spec.epochs))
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
        session.checkpoint(len(result.history), {})
    if result.best_state is not None:
        model.load_state_dict(result.best_state)
    return result


def _register_parts(parts: StatefulParts, model, optimizer, generator, trainer, result: PretrainResult,
                    average: WeightAverage | None) -> None:
    """Every stateful part of a pre-training run, as its state file holds them."""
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
    parameters = registry.parameters(factory)
    options = {**({"checkpoint": None} if "checkpoint" in parameters else {}), **(options or {})}
    encoder_loss = None
    if "encoder" in parameters:
        options["encoder"], encoder_loss = train_grid_encoder(GridPatches(), steps=encoder_steps, seed=seed)
    torch.manual_seed(seed)
    model = registry.construct("predictors", name, factory, options)
    if not any(p.requires_grad for p in model.parameters()) or not callable(getattr(model, "save", None)):
        raise UserError(f"predictor '{name}' has nothing to pre-train (no trainable parameters or no save())")
    return model, encoder_loss


@dataclass(frozen=True)
class TrackedSpec(SessionSpec):
    """Where a pre-training or an evaluation runs, and how the plugins record it (default: no
    plugins; ``checkpoint``: the state file written after every epoch, which ``resume`` continues
    where it exists; an empty ``run_name``: ``pretrain PREDICTOR eEPOCHS sSEED``)."""

    device: torch.device | str = "cpu"
    precision: str = "fp32"
    config: Mapping[str, Any] | None = None
    """The run's parameters as trackers record them (None: the spec's, :meth:`PretrainSpec.flat`)."""


@dataclass
class Pretrained:
    """A pre-training run inside its session: the model (its best epoch), the outcome, the data summary."""

    model: torch.nn.Module
    outcome: PretrainResult
    data: dict[str, Any]
    session: Lifecycle


def _load_data(spec: PretrainSpec, model: torch.nn.Module) -> tuple[TensorDict, TensorDict | None, dict[str, Any]]:
    """The training and validation examples of ``spec`` for ``model``, and their counts."""
    extractors = model.feature_extractors()
    examples, counts = scene_examples(spec.data, spec.scenes, extractors, spec.stride, mirror=spec.mirror,
                                      scales=spec.scales, reverse=spec.reverse)
    validation, val_counts = (scene_examples(spec.data, spec.val_scenes, extractors, spec.val_stride)
                              if spec.val_scenes else (None, {}))
    return examples, validation, {"n_train": len(examples), "train_counts": counts, "val_counts": val_counts,
                                  "n_val": len(validation) if validation is not None else 0}


@contextlib.contextmanager
def pretraining(spec: PretrainSpec, where: TrackedSpec) -> Iterator[Pretrained]:
    """Build, feed and train ``spec``'s predictor as one tracked run (its epoch progress and weight
    average joined to ``where.plugins``); the body gets it trained and ends the run
    (``Pretrained.session.end``). Without the run, a tracker would get the epochs' metrics with no
    record to put them in."""
    state = Path(where.checkpoint) if where.checkpoint is not None else None
    resuming = where.resume and state is not None and state.is_file()
    done = checkpoint_io.load(state).get("tasks_learned", 0) if resuming else 0  # epochs
    progress = EpochProgress(spec.epochs, done=min(done, spec.epochs))
    average = WeightAverage(spec.average) if spec.average else None
    session = Lifecycle(where.plugin_set([]), [progress, *([average] if average else [])], MODEL_KEY, where.device,
                        where.precision)
    name = where.run_name or f"pretrain {spec.predictor} e{spec.epochs} s{spec.seed}"
    kept = dataclasses.replace(where, run_name=name, checkpoint=state, resume=resuming)
    with session.running("pretrain", spec.fingerprint(), where.config or spec.flat(), kept):
        model, encoder_loss = fresh_predictor(spec.predictor, spec.seed, spec.encoder_steps, dict(spec.options))
        model = model.to(where.device)
        if average is not None:
            average.attach(model)
        examples, validation, data = _load_data(spec, model)
        outcome = pretrain(model, examples, spec, session, validation, progress, average)
        progress.close()
        data.update(encoder_loss=encoder_loss,
                    val_cv_distance_m=distance_from_cv(model, validation) if validation is not None else None)
        yield Pretrained(model, outcome, data, session)


def pretrain_tracked(spec: PretrainSpec, where: TrackedSpec) -> tuple[torch.nn.Module, PretrainResult]:
    """One protocol fold's pre-training as one tracked run (:func:`pretraining`): the model of its
    best epoch and the outcome."""
    with pretraining(spec, where) as run:
        best = run.outcome.best
        run.session.end({**spec.flat(), "steps": run.outcome.steps, "best_epoch": run.outcome.best_epoch,
                         "n_train": run.data["n_train"], "val": best and {"ade": best.val_ade, "fde": best.val_fde}})
    return run.model, run.outcome


def save_pretrained(model: torch.nn.Module, path: str | Path, **meta: Any) -> Path:
    """Write ``model``'s checkpoint (its own ``save``), unless it is a dead network."""
    dead = checkpoint_io.dead_share(model.state_dict())
    if dead > checkpoint_io.DEAD_LIMIT:
        raise UserError(f"{path}: not written: {dead:.0%} of the trained parameters are zero or subnormal "
                        "(a dead network; see docs/pretraining.md)")
    return model.to("cpu").save(path, **meta)


def pretrain_to_file(spec: PretrainSpec, where: TrackedSpec, out: str | Path, test_scenes: Sequence[str],
                     test_stride: int) -> tuple[dict[str, Any], EvalResult | None]:
    """One tracked pre-training run, start to end (:func:`pretraining`): its best epoch saved to
    ``out`` and evaluated on ``test_scenes``. Returns the summary (the ``--json`` of ``scl pretrain``)
    and the test result."""
    started = time.perf_counter()
    with pretraining(spec, where) as run:
        model, outcome, data = run.model, run.outcome, run.data
        result, test_counts = (evaluate_scenes(model, spec.data, test_scenes, test_stride, where.precision)
                               if test_scenes else (None, {}))
        if result is not None:
            run.session.hooks.scl_evaluation(task=TaskInfo(0, "eth_ucy"), step=outcome.steps, results={"test": result})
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
                   "test": result and result.summary(), "test_counts": test_counts, "out": str(out),
                   **run.session.run.info}
        save_pretrained(model, out, **{k: v for k, v in summary.items() if isinstance(v, (int, float, str))})
        final, _ = run.session.end({**summary, "wall_s": time.perf_counter() - started})
    return final, result


def evaluate_tracked(model: torch.nn.Module, data: str | Path, scenes: Sequence[str], stride: int,
                     where: TrackedSpec) -> tuple[EvalResult, dict[str, Any]]:
    """:func:`evaluate_scenes` as one tracked run (``where.config``: its parameters): the result and
    the run result (summary, window counts, parameters and what the plugins add)."""
    result, counts = evaluate_scenes(model, data, scenes, stride, where.precision)
    session = Lifecycle(where.plugin_set([]), [], "evaluate", where.device, where.precision)
    named = SessionSpec(run_name=where.run_name, tags=where.tags)  # no parent, no checkpoint
    with session.running("evaluate", None, dict(where.config or {}), named):
        session.hooks.scl_evaluation(task=TaskInfo(0, "eth_ucy"), step=0, results={"eth_ucy": result})
        final, _ = session.end({**result.summary(), "counts": counts, **(where.config or {})})
    return result, final
