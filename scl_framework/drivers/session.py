"""One session: the objects of a run, its lifecycle, and every stateful part in one checkpoint.

Every driver runs through a :class:`Lifecycle`: the plugins' record of the run, its
stateful parts and its checkpoint. A :class:`Session` is the lifecycle of a
continual-learning run: the sequence driver
(:func:`~scl_framework.drivers.sequence.run_sequence`: ``scl run``, ``scl stream``,
the cells of ``scl reproduce``), the task-free driver
(:func:`~scl_framework.drivers.task_free.run_task_free`: ``scl stream --boundaries``)
and the live learner (:class:`~scl_framework.drivers.online_learner.OnlineLearner`).
From a :class:`~scl_framework.core.config.RunConfig` it builds the predictor, the
strategies and the trainer, and registers every stateful part (model, strategies,
RNGs, trainer step; a driver adds its own, e.g. the boundary detector) in one
:class:`~scl_framework.drivers.checkpoint.StatefulParts`. Pre-training and the
evaluation protocols build their own objects and run them through a plain
:class:`Lifecycle` (:mod:`scl_framework.drivers.pretraining`). The run's own hook
objects (strategies, recorders) join the command's one plugin manager
(:class:`~scl_framework.learning.plugin_set.PluginSet`) for the run's time.

The lifecycle is the session's: :meth:`Lifecycle.running` flushes subnormal floats
(:mod:`scl_framework.core.numerics`), reads the checkpoint to continue, starts
the tracked run (:class:`~scl_framework.drivers.tracked.TrackedRun`) and
reports a failure to the plugins; inside it a driver calls
:meth:`Session.restore` (once its starting model has been evaluated),
:meth:`Session.checkpoint` after every task (trackers flushed first) and :meth:`Session.end` with its
result. The checkpoint format is :mod:`scl_framework.drivers.checkpoint`.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import torch

from scl_framework.core import numerics
from scl_framework.core.config import RunConfig, resolve_decay
from scl_framework.drivers import checkpoint as checkpoints
from scl_framework.drivers.checkpoint import Part, PartList, RngState, StatefulParts
from scl_framework.drivers.tracked import TrackedRun
from scl_framework.learning import factories
from scl_framework.learning.plugin_set import PluginSet
from scl_framework.learning.trainer import Trainer

PLAYS_FRAMES = ("sequence", "online")
"""The drivers that play the stream's frames to the plugins (``scl_stream_frames``)."""
_NOT_CONFIG = ("device", "plugins", "train.eval_batch_size")
"""Fields that change where a run computes or what records it, not what it learns."""
_ADDED = {"precision": "fp32", "train.eval_sets": "all", "train.decoupled_weight_decay": False}
"""Fields left out of fingerprints at their defaults, so that a checkpoint keeps its fingerprint
when such a field is added to the configuration."""


@dataclass(frozen=True)
class SessionSpec:
    """How a run is recorded and kept, beside what it learns (its :class:`RunConfig`)."""

    plugins: PluginSet | None = None
    """The command's plugins, configured (None: those ``config.plugins`` names, configured with
    ``plugin_options``, e.g. ``{"tracking_uri": ...}``)."""
    plugin_options: Mapping[str, Any] | None = None
    extra_plugins: Sequence[Any] = ()
    """The caller's own hook objects, registered after the plugins."""
    run_name: str | None = None
    tags: Mapping[str, str] | None = None
    """Labels of the run for trackers, beside the session's own."""
    parent: Mapping[str, Any] | None = None
    """The info of the study the run belongs to."""
    checkpoint: str | Path | None = None
    """Where the session is saved after every task (None: nowhere)."""
    resume: bool = False
    """Continue the checkpoint."""

    def plugin_set(self, names: Sequence[str] | None = None) -> PluginSet:
        """:attr:`plugins`, or those ``names`` names (None: every installed one), configured
        (:meth:`PluginSet.given`)."""
        return PluginSet.given(self.plugins, names, self.plugin_options)


def fingerprint(config_flat: Mapping[str, Any], extra: Any = None) -> str:
    """What a checkpoint belongs to: the configuration (less :data:`_NOT_CONFIG`) and ``extra``."""
    content = {k: v for k, v in config_flat.items()
               if k not in _NOT_CONFIG and not (k in _ADDED and v == _ADDED[k])}
    return hashlib.sha256(json.dumps([content, extra], sort_keys=True, default=str).encode()).hexdigest()[:16]


def model_key(config: RunConfig) -> str:
    """What a checkpoint's model and strategy states fit: predictor, strategy and their options."""
    return fingerprint({"predictor": config.predictor, "predictor_options": config.predictor_options,
                        "strategy": config.strategy, "strategy_options": config.strategy_options})


class Lifecycle:
    """A run's record in the plugins, its stateful parts and its checkpoint: what every driver's run
    shares (see module docstring). ``plugins``: the command's :class:`PluginSet`, configured;
    ``joined``: the run's own hook objects, joined to it until the run ends; ``model_key``: what a
    checkpoint's parts must fit; ``device`` and ``precision``: where the run computes."""

    def __init__(self, plugins: PluginSet, joined: Sequence[Any], model_key_: str,
                 device: torch.device | str = "cpu", precision: str = "fp32") -> None:
        self.device, self.precision = device, precision
        self.plugin_set, self.joined = plugins, list(joined)
        self.hooks = plugins.join(self.joined)
        self.run = TrackedRun(self.hooks)
        self.model_key = model_key_
        self.parts = StatefulParts()
        """Every stateful part a checkpoint holds; drivers register their own (:meth:`StatefulParts.register`)."""
        self._driver, self._fingerprint, self._path = "sequence", "", None
        self._saved: dict[str, Any] | None = None

    def begin(self, driver: str, fingerprint_: str | None, config: Mapping[str, Any], run_name: str,
              tags: Mapping[str, str] | None = None, parent: Mapping[str, Any] | None = None,
              checkpoint: str | Path | None = None, resume: bool = False) -> None:
        """Read the checkpoint to continue (with ``resume``; checked, loaded by :meth:`restore`) and
        start the tracked run (``scl_run_start``; a continued run continues its record).
        ``fingerprint_``: the run a checkpoint must belong to (None: any of the model key)."""
        self._driver, self._fingerprint, self._path = driver, fingerprint_ or self.model_key, checkpoint
        self._saved = checkpoints.read(checkpoint, driver, self.model_key, fingerprint_) if resume else None
        own = self._saved is not None and self._saved["driver"] == driver
        self.run.start(config, run_name, tags, parent, self._saved["run_info"] if own else None,
                       plays_frames=driver in PLAYS_FRAMES)

    @contextmanager
    def running(self, driver: str, fingerprint_: str | None, config: Mapping[str, Any],
                spec: SessionSpec = SessionSpec()) -> Iterator[Any]:
        """The run's body: :meth:`begin` as ``spec`` says (its name, tags, parent and checkpoint),
        subnormals flushed, a failure reported (``scl_run_failed``); the run's own hook objects leave
        the plugin set at its end (:meth:`close`)."""
        try:
            with numerics.subnormals_flushed():
                self.begin(driver, fingerprint_, config, spec.run_name, spec.tags, spec.parent, spec.checkpoint,
                           spec.resume)
                with self.run.failing():
                    yield self
        finally:
            self.close()

    def restore(self) -> dict[str, Any] | None:
        """Load the checkpoint :meth:`begin` read into every registered part; the driver's position
        (what it passed to :meth:`checkpoint`), or None for a fresh run."""
        if self._saved is None:
            return None
        self.parts.load_state_dict(self._saved["parts"], self._path, self._saved["driver"] == self._driver)
        return {"tasks_learned": self._saved["tasks_learned"], "driver": self._saved["driver"],
                **self._saved["progress"]}

    def checkpoint(self, tasks_learned: int, progress: Mapping[str, Any]) -> Path | None:
        """Write every registered part and the driver's position (no-op without a checkpoint path),
        after the plugins sent what they tracked (``scl_before_checkpoint``)."""
        if self._path is None:
            return None
        self.hooks.scl_before_checkpoint(path=Path(self._path))
        return checkpoints.write(self._path, self._driver, self.model_key, self._fingerprint, self.parts,
                                 tasks_learned, progress, self.run.info)

    def end(self, result: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
        """End the tracked run (``scl_run_end``): the final result and the plugins' report lines."""
        final = self.run.end(result)
        lines = self.run.report_lines(final)
        self.close()
        return final, lines

    def close(self) -> None:
        """The run's own hook objects leave the command's plugin set (again: nothing happens)."""
        self.plugin_set.leave(self.joined)


class Session(Lifecycle):
    """Everything one run is made of, built from ``config``, and its lifecycle (see module docstring).

    ``plugins``: the command's :class:`PluginSet` (configured once for the whole command); without
    one, the plugins ``config.plugins`` names (None: every installed one) are built and configured
    with ``plugin_options`` (e.g. ``{"tracking_uri": "sqlite:///runs.db"}``). ``extra_plugins``:
    objects registered after them (a caller's own hooks); ``predictor``: a model to use instead of
    building ``config.predictor``.

    Building a session checks ``config.device`` and ``config.precision`` (one-line errors). Its
    trainer flushes subnormal floats to zero while it adapts or evaluates, in whichever thread
    that runs (the live learner's adaptation thread too).
    """

    def __init__(self, config: RunConfig, plugin_options: Mapping[str, Any] | None = None,
                 extra_plugins: Sequence[Any] = (), predictor: torch.nn.Module | None = None,
                 plugins: PluginSet | None = None) -> None:
        key = model_key(config)
        self.device, self.precision = numerics.prepare(config.device, config.precision)
        torch.manual_seed(config.seed)
        self.predictor = (predictor if predictor is not None
                          else factories.build_predictor(config.predictor, config.predictor_options))
        self.predictor = self.predictor.to(self.device)
        self.config = config = dataclasses.replace(config, train=resolve_decay(config.train, self.predictor))
        """The run's configuration, with the predictor's default weight decay resolved (the caller's is
        left as it was)."""
        self.strategies = factories.build_strategies(config.strategy, config.strategy_options, config.seed)
        plugin_set = PluginSet.given(plugins, config.plugins, plugin_options)
        super().__init__(plugin_set, [*self.strategies, *extra_plugins], key, self.device, self.precision)
        self.plugins = [*plugin_set.plugins, *extra_plugins]
        self.generator = torch.Generator().manual_seed(config.seed)
        self.trainer = Trainer(self.predictor, self.hooks, config.train, generator=self.generator,
                               precision=self.precision)
        self.parts.register("model", self.predictor)
        self.parts.register("strategies", PartList(self.strategies))
        self.parts.register("rng", RngState(self.generator))
        self.parts.register("trainer", Part(lambda: {"step": self.trainer.step},
                                            lambda state: setattr(self.trainer, "step", state["step"])))

    @property
    def method(self) -> str:
        """What learns: the strategy, or for a predictor that does not learn (``cv``) its name."""
        return self.config.strategy if self.predictor.trainable else self.config.predictor

    def run_tags(self, extra: Mapping[str, str] | None = None) -> dict[str, str]:
        """Labels of the run for trackers: what a person filters and groups runs by."""
        config = self.config
        return {"method": self.method, "strategy": config.strategy if self.predictor.trainable else "none",
                "predictor": config.predictor, "seed": str(config.seed), "tasks": ",".join(config.tasks),
                **dict(extra or {})}

    def default_run_name(self) -> str:
        """``ewc s0 lstm_grid square-obstacle-hall``: method and seed first, where a truncated column shows them."""
        what = "" if not self.predictor.trainable else f" {self.config.predictor}"
        return f"{self.method} s{self.config.seed}{what} {'-'.join(self.config.tasks)}"

    def tracked_config(self, config: Mapping[str, Any]) -> dict[str, Any]:
        """``config`` (flat) as trackers record it: the options of the strategies that run, every one
        with its effective value (defaults included, ``strategy_options.PART.OPTION``), and none of a
        strategy that does not run (a profile's ``ewc`` options in a cell without EWC; a ``cv`` cell)."""
        kept = {k: v for k, v in config.items() if not k.startswith("strategy_options")}
        if self.predictor.trainable:
            for part, values in factories.effective_options(self.config.strategy, self.config.strategy_options).items():
                kept.update({f"strategy_options.{part}.{option}": value for option, value in values.items()})
        return kept

    def begin(self, driver: str, fingerprint_: str | None, config: Mapping[str, Any], run_name: str | None = None,
              tags: Mapping[str, str] | None = None, parent: Mapping[str, Any] | None = None,
              checkpoint: str | Path | None = None, resume: bool = False) -> None:
        """:meth:`Lifecycle.begin` with ``config`` as trackers record it (:meth:`tracked_config`), the
        run's tags (:meth:`run_tags`) and, without ``run_name``, :meth:`default_run_name`."""
        super().begin(driver, fingerprint_, self.tracked_config(config), run_name or self.default_run_name(),
                      self.run_tags(tags), parent, checkpoint, resume)
