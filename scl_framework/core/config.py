"""The configuration of a run: one dataclass, defaults from the paper, budgets by name.

A configuration comes from defaults, then an optional TOML or JSON file
(``--config``), then command-line flags. :meth:`RunConfig.flat` is what
tracking plugins log as parameters: the fully resolved configuration. Where a
run is recorded is not part of it: each plugin owns its options
(``scl_add_options`` / ``scl_configure`` in :mod:`scl_framework.learning.hookspecs`).
"""
from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scl_framework.core.errors import UserError

PRECISIONS = ("fp32", "bf16")
"""``--precision``: see :mod:`scl_framework.core.numerics`."""


@dataclass(frozen=True)
class TrainConfig:
    """How one task is learned."""

    steps: int = 250
    """Optimiser steps per task (the authors' driver: 250 steps of batch 20)."""
    batch_size: int = 20
    lr: float = 1e-3
    weight_decay: float = 0.0
    """The optimiser of the authors' experiment driver, which made the paper's tables: Adam, lr 1e-3,
    no weight decay. The paper's hyperparameter table (lr 2e-3, L2 5e-4, their ROS node's training
    routine) is ``examples/configs/paper_table.toml``; under Adam its L2 shrinks most of a
    pre-trained model's weights within one paper-budget run (docs/reproduction.md)."""
    decoupled_weight_decay: bool | None = None
    """False: the paper's L2 term, added to the gradient (``torch.optim.Adam``). True: AdamW's
    decoupled decay. None: the predictor's default (its ``decoupled_weight_decay`` attribute,
    resolved by the session that builds the predictor, :func:`resolve_decay`; elsewhere the
    paper's coupled L2). Under Adam a coupled L2 pulls every weight whose loss gradient is weak
    towards zero at the full learning rate (Adam normalises the summed gradient): pre-training
    from a CV start with it collapsed the whole network, and online it shrinks most of a
    pre-trained model's weights within one paper-budget run (docs/predictors.md)."""
    grad_clip: float = 0.5
    eval_every: int = 50
    """Evaluate during a task every this many steps (0: only after the task)."""
    eval_sets: str = "all"
    """Which validation sets the evaluations during a task cover: ``all`` (every task's: the
    learning curves of every task), ``seen`` (the tasks learned so far and the current one: the
    forgetting curves, no forward transfer) or ``current`` (the current task's only). After a
    task every set is evaluated, whatever this says: the error matrix needs them all."""
    eval_batch_size: int = 1024
    """Validation examples per forward pass (all validation sets are joined into big batches)."""

    def __post_init__(self) -> None:
        if self.eval_sets not in EVAL_SETS:
            raise UserError(f"unknown eval_sets '{self.eval_sets}'; known: {', '.join(EVAL_SETS)}")
        if self.eval_every < 0 or self.eval_batch_size < 1:
            raise UserError(f"eval_every must be >= 0 and eval_batch_size >= 1, got {self.eval_every} "
                            f"and {self.eval_batch_size}")


EVAL_SETS = ("all", "seen", "current")


BUDGETS: dict[str, dict[str, Any]] = {
    # the authors' experiment driver: 250 optimiser steps of batch 20 per task, evaluated every 50
    "paper": {"steps": 250, "eval_every": 50},
    # for demos and tests: a fifth of the steps, same data
    "quick": {"steps": 50, "eval_every": 10},
    # a cell of `scl reproduce --quick` (experiments/profiles.py): 100 steps on 60 s of each environment
    "reproduce-quick": {"steps": 100, "eval_every": 25},
}
"""Training budgets by name (``TrainConfig`` fields). One name, one meaning: ``quick`` is the same in
``scl run`` and ``scl stream``; ``scl reproduce --quick`` runs ``reproduce-quick``, a budget of its own."""

BUDGET_DATA: dict[str, dict[str, Any]] = {
    "reproduce-quick": {"task_length": 60.0, "val_size": 60, "stride": 3, "environment_options": {"val_duration": 60.0}},
}
"""The data a budget implies, where it is not the run's default (``RunConfig`` fields, under any the
configuration file or the command line sets): ``scl run --budget reproduce-quick`` learns on the data
of a ``scl reproduce --quick`` cell."""


@dataclass
class RunConfig:
    """Everything that determines one continual-learning sequence."""

    predictor: str = "lstm_grid"
    """A registered predictor; ``lstm_grid`` starts from the shipped ETH/UCY checkpoint."""
    strategy: str = "vanilla"
    """A strategy, a ``+`` combination, with options where written: ``lwf[lam=10]``, ``scl[ewc.lam=500]``."""
    tasks: list[str] = field(default_factory=lambda: ["square", "obstacle", "hall"])
    agents: int | None = None
    """Pedestrians per environment (None: each environment's default)."""
    seed: int = 0
    budget: str = "quick"
    task_length: float = 200.0
    """T: stream seconds aggregated per task."""
    val_size: int = 100
    """L_v: validation examples per task, never trained on."""
    t_tbptt: int = 15
    t_pred: int = 15
    stride: int = 1
    """Steps between two consecutive training examples of one pedestrian."""
    train: TrainConfig = field(default_factory=TrainConfig)
    predictor_options: dict[str, Any] = field(default_factory=dict)
    strategy_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Options per strategy part, e.g. ``{"ewc": {"lam": 1e6}, "coreset": {"size": 100}}``."""
    environment_options: dict[str, Any] = field(default_factory=dict)
    plugins: list[str] | None = None
    """Plugins to use, by entry-point name (None: every installed plugin)."""
    device: str = "cpu"
    """Where the model computes: ``cpu``, ``cuda``, ``cuda:N`` or ``mps`` (checked where it runs,
    :func:`scl_framework.core.numerics.check_device`)."""
    precision: str = "fp32"
    """``fp32``, or ``bf16``: forward passes of training and evaluation under bf16 autocast
    (parameters, gradients and optimiser stay fp32), where the device computes bf16 natively."""

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise UserError(f"unknown precision '{self.precision}'; known: {', '.join(PRECISIONS)}")
        if self.budget not in BUDGETS:
            raise UserError(f"unknown budget '{self.budget}'; known: {', '.join(BUDGETS)}")
        from scl_framework.core.method_spec import parse_method

        parse_method(self.strategy)  # NAME or NAME[key=value,...]: a one-line error otherwise
        if isinstance(self.train, dict):
            self.train = TrainConfig(**self.train)
        if not self.tasks:
            raise UserError("at least one task is needed")
        if self.agents is not None and self.agents < 1:
            raise UserError(f"--agents must be at least 1, got {self.agents}")

    @classmethod
    def resolve(cls, file: str | Path | None = None, **overrides: Any) -> "RunConfig":
        """Defaults <- ``file`` (TOML/JSON) <- non-None ``overrides``; the budget sets train steps
        unless the file sets them explicitly. ``overrides["train"]`` (a dict) is merged over the
        file's ``[train]``, its None values left out (e.g. ``train={"eval_every": None}``)."""
        values: dict[str, Any] = load_config_file(file) if file else {}
        train_overrides = {k: v for k, v in (overrides.pop("train", None) or {}).items() if v is not None}
        values.update({k: v for k, v in overrides.items() if v is not None})
        budget = values.get("budget", cls.budget)
        if budget not in BUDGETS:
            raise UserError(f"unknown budget '{budget}'; known: {', '.join(BUDGETS)}")
        train = {**BUDGETS[budget], **values.pop("train", {}), **train_overrides}
        values = {**BUDGET_DATA.get(budget, {}), **values}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise UserError(f"unknown configuration key(s): {', '.join(unknown)}")
        try:
            return cls(train=TrainConfig(**train), **values)
        except TypeError as exc:
            raise UserError(f"bad configuration: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def flat(self) -> dict[str, Any]:
        """``{"train.lr": 0.002, "tasks": "square,obstacle,hall", ...}``: the configuration as params."""
        out: dict[str, Any] = {}

        def walk(prefix: str, value: Any) -> None:
            if isinstance(value, dict):
                for key, item in value.items():
                    walk(f"{prefix}.{key}" if prefix else str(key), item)
                if not value and prefix:
                    out[prefix] = "{}"
            elif isinstance(value, list):
                out[prefix] = ",".join(map(str, value))
            else:
                out[prefix] = value

        walk("", self.to_dict())
        return out


def resolve_decay(train: TrainConfig, predictor: Any) -> TrainConfig:
    """``train`` with an unset ``decoupled_weight_decay`` replaced by the predictor's default (its
    ``decoupled_weight_decay`` attribute; False, the paper's coupled L2, without one). Resolved where
    the predictor is built (the session), so that building a configuration imports no model."""
    if train.decoupled_weight_decay is not None:
        return train
    return dataclasses.replace(train, decoupled_weight_decay=bool(getattr(predictor, "decoupled_weight_decay", False)))


def load_config_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: configuration file not found")
    text = path.read_text()
    try:
        return json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UserError(f"{path}: cannot parse configuration ({exc})") from None
