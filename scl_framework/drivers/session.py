"""One session: the objects of a run, its tracked record and its one checkpoint format.

Both drivers use it: :func:`~scl_framework.drivers.sequence.run_sequence`
(``scl run``, ``scl stream``, the cells of ``scl reproduce``) and
:class:`~scl_framework.drivers.online_learner.OnlineLearner` (the live API).
A :class:`Session` builds, from a :class:`~scl_framework.core.config.RunConfig`,
the predictor, the strategies, the plugins, the plugin manager that joins them
(with their options) and the trainer; :class:`TrackedRun` wraps the run in the
plugins' start / end / failed hooks; :meth:`Session.save` and
:meth:`Session.restore` write and read the one checkpoint format.

Checkpoint format 2 (a plain nested structure, see :mod:`scl_framework.core.checkpoint_io`)::

    {"format": "scl-session", "version": 2,
     "driver": "sequence" | "online",    # who wrote it
     "model_key": str,                   # predictor, strategy and their options
     "fingerprint": str,                 # what the driver's run is (config and data)
     "model": state_dict, "strategies": [state_dict, ...], "rng": {...},
     "trainer_step": int, "tasks_learned": int,
     "run_info": {...},                  # what plugins returned at the run's start
     "progress": {...}}                  # the driver's own bookkeeping

A driver continues its own checkpoints of the same fingerprint. The live
learner also starts from a ``sequence`` checkpoint of the same model key (a
model adapted on recordings with ``scl stream``, then deployed); the other way
round, a live learner's checkpoint is refused by ``scl stream --resume``: it
has no task sequence to continue.
"""
from __future__ import annotations

import hashlib
import json
import random
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import torch

from scl_framework.core import checkpoint_io, numerics
from scl_framework.core.config import RunConfig, resolve_decay
from scl_framework.core.errors import UserError
from scl_framework.learning import factories
from scl_framework.learning.trainer import Trainer

FORMAT, VERSION = "scl-session", 2
DRIVERS = ("sequence", "online")
_NOT_CONFIG = ("device", "plugins", "train.eval_batch_size")
"""Fields that change where a run computes or what records it, not what it learns."""
_ADDED = {"precision": "fp32", "train.eval_sets": "all", "train.decoupled_weight_decay": False}
"""Fields added after format 2, at their defaults left out of fingerprints: the checkpoints written
before them still resume."""


def fingerprint(config_flat: Mapping[str, Any], extra: Any = None) -> str:
    """What a checkpoint belongs to: the configuration (less :data:`_NOT_CONFIG`) and ``extra``."""
    content = {k: v for k, v in config_flat.items()
               if k not in _NOT_CONFIG and not (k in _ADDED and v == _ADDED[k])}
    return hashlib.sha256(json.dumps([content, extra], sort_keys=True, default=str).encode()).hexdigest()[:16]


def model_key(config: RunConfig) -> str:
    """What a checkpoint's model and strategy states fit: predictor, strategy and their options."""
    return fingerprint({"predictor": config.predictor, "predictor_options": config.predictor_options,
                        "strategy": config.strategy, "strategy_options": config.strategy_options})


def rng_state(generator: torch.Generator) -> dict[str, Any]:
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {"torch": torch.get_rng_state(), "generator": generator.get_state(),
            "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)],
            "python": json.dumps(random.getstate())}


def set_rng_state(state: Mapping[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    generator.set_state(state["generator"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    version, internal, gauss = json.loads(state["python"])
    random.setstate((version, tuple(internal), gauss))


class TrackedRun:
    """A run's record in the plugins: ``scl_run_start``, then ``scl_run_end`` or ``scl_run_failed``."""

    def __init__(self, hooks) -> None:
        self.hooks = hooks
        self.info: dict[str, Any] = {}
        """What the plugins returned at the start (e.g. ``{"mlflow_run_id": ...}``)."""
        self.active = False

    def start(self, config: Mapping[str, Any], run_name: str, tags: Mapping[str, str] | None = None,
              parent: Mapping[str, Any] | None = None, resumed: Mapping[str, Any] | None = None) -> dict[str, Any]:
        for part in self.hooks.scl_run_start(config=dict(config), run_name=run_name, tags=dict(tags or {}),
                                             parent=dict(parent or {}), resumed=dict(resumed or {})):
            self.info.update(part or {})
        self.active = True
        return self.info

    def end(self, result: Mapping[str, Any]) -> dict[str, Any]:
        """The run result with what the plugins add to it (e.g. the final ``mlflow_run_id``)."""
        final = {**result, **self.info}
        for extra in self.hooks.scl_run_end(result=final):
            final.update(extra or {})
        self.active = False
        return final

    def fail(self, error: BaseException) -> None:
        if self.active:
            self.active = False
            self.hooks.scl_run_failed(error=error)

    @contextmanager
    def failing(self) -> Iterator["TrackedRun"]:
        """Reports an exception of the body to the plugins (``scl_run_failed``) before it propagates."""
        try:
            yield self
        except BaseException as error:
            self.fail(error)
            raise

    def report_lines(self, result: Mapping[str, Any]) -> list[str]:
        return [line for lines in self.hooks.scl_report_lines(result=dict(result)) if lines for line in lines]


def plugin_hooks(plugins: Sequence[Any], options: Mapping[str, Any] | None = None):
    """The hooks of ``plugins`` (objects) in one plugin manager, configured with ``options``."""
    hooks = factories.plugin_manager(plugins).hook
    hooks.scl_configure(options=dict(options or {}))
    return hooks


class Session:
    """Everything one run is made of, built from ``config`` (see module docstring).

    ``plugin_options``: options for the plugins (the parsed command line, or e.g.
    ``{"tracking_uri": "sqlite:///runs.db"}``); ``extra_plugins``: objects registered after the
    installed plugins (a caller's own hooks); ``predictor``: a model to use instead of building
    ``config.predictor``.

    Building a session checks ``config.device`` and ``config.precision`` (one-line errors). Its
    trainer flushes subnormal floats to zero while it adapts or evaluates, in whichever thread
    that runs (the live learner's adaptation thread too): see :mod:`scl_framework.core.numerics`.
    """

    def __init__(self, config: RunConfig, plugin_options: Mapping[str, Any] | None = None,
                 extra_plugins: Sequence[Any] = (), predictor: torch.nn.Module | None = None) -> None:
        self.device, self.precision = numerics.prepare(config.device, config.precision)
        torch.manual_seed(config.seed)
        self.config = config
        self.predictor = (predictor if predictor is not None
                          else factories.build_predictor(config.predictor, config.predictor_options))
        self.predictor = self.predictor.to(self.device)
        config.train = resolve_decay(config.train, self.predictor)  # the predictor's default weight decay
        self.strategies = factories.build_strategies(config.strategy, config.strategy_options, config.seed)
        self.plugins = [*factories.build_plugins(config.plugins), *extra_plugins]
        self.hooks = plugin_hooks([*self.strategies, *self.plugins], plugin_options)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.trainer = Trainer(self.predictor, self.hooks, config.train, generator=self.generator,
                               precision=self.precision)
        self.run = TrackedRun(self.hooks)
        self.model_key = model_key(config)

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

    # --- the one checkpoint format ----------------------------------------------------------------

    def save(self, path: str | Path, driver: str, fingerprint_: str, tasks_learned: int,
             progress: Mapping[str, Any]) -> Path:
        """Write the session's state after ``tasks_learned`` tasks (atomically)."""
        assert driver in DRIVERS, driver
        return checkpoint_io.save_atomic({
            "format": FORMAT, "version": VERSION, "driver": driver, "model_key": self.model_key,
            "fingerprint": fingerprint_, "model": self.predictor.state_dict(),
            "strategies": [s.state_dict() for s in self.strategies], "rng": rng_state(self.generator),
            "trainer_step": self.trainer.step, "tasks_learned": tasks_learned, "run_info": dict(self.run.info),
            "progress": dict(progress),
        }, path)

    def read_checkpoint(self, path: str | Path, driver: str, fingerprint_: str | None = None
                        ) -> dict[str, Any] | None:
        """A checkpoint this session may continue from (None if ``path`` does not exist), checked
        but not yet loaded (:meth:`load`). ``fingerprint_``: the run it must belong to (None: any
        run of the same model key, which only the live learner accepts)."""
        path = Path(path)
        if not path.is_file():
            return None
        state = checkpoint_io.load(path)
        if state.get("format") != FORMAT or state.get("version") != VERSION:
            raise UserError(f"{path}: not a checkpoint of this version of scl-framework (format "
                            f"{state.get('format', 'unknown')} {state.get('version', '?')}); start without it")
        written_by = state["driver"]
        if written_by != driver and not (driver == "online" and written_by == "sequence"):
            raise UserError(f"{path}: a checkpoint of the live learner (OnlineLearner) has no task sequence to "
                            "continue; start the run without --resume, or load it with OnlineLearner")
        if state["model_key"] != self.model_key:
            raise UserError(f"{path}: checkpoint of another predictor or strategy; remove it or start without it")
        if fingerprint_ is not None and state["fingerprint"] != fingerprint_:
            raise UserError(f"{path}: checkpoint of another configuration; remove it or run without --resume")
        if len(state["strategies"]) != len(self.strategies):
            raise UserError(f"{path}: checkpoint has {len(state['strategies'])} strategy states, "
                            f"the run has {len(self.strategies)} strategies")
        return state

    def load(self, state: Mapping[str, Any]) -> None:
        """Continue from a checkpoint read by :meth:`read_checkpoint`: model, strategies, RNG, step."""
        self.predictor.load_state_dict(state["model"])
        for strategy, strategy_state in zip(self.strategies, state["strategies"]):
            strategy.load_state_dict(strategy_state)
        set_rng_state(state["rng"], self.generator)
        self.trainer.step = state["trainer_step"]
