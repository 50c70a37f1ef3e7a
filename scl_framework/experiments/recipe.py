"""The pre-training recipe of a benchmark's per-fold models: the shipped checkpoint's, plus overrides.

Both ETH/UCY protocols (:mod:`~scl_framework.experiments.loo`,
:mod:`~scl_framework.experiments.eth_ucy_protocol`) train every learned predictor
once per fold. By default a fold trains with the recipe recorded in the predictor's
shipped checkpoint JSON (``data/checkpoints/<name>.json``: epochs, augmentation,
averaging, optimiser and constructor options), so that a fold model is what
``scl pretrain`` ships, trained on other scenes. Any ``scl pretrain`` option given
to the protocol replaces the recorded value; :func:`recipe_of` is what the
protocols write into their JSON.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import scl_framework
from scl_framework.drivers.pretraining import PRETRAIN, PretrainSpec, TrackedSpec
from scl_framework.learning.plugin_set import PluginSet

CHECKPOINTS = Path(scl_framework.__file__).parent / "data" / "checkpoints"
OVERRIDABLE = ("epochs", "stride", "mirror", "loss", "schedule", "scales", "reverse", "average", "options", "lr",
               "weight_decay")
"""The recipe's parts a protocol option may replace (``scl pretrain``'s flags of the same names)."""


@dataclass(frozen=True)
class ProtocolSpec:
    """How a protocol trains its per-fold models, and where it writes and records them."""

    out: str | Path
    """The folder of the table, the rows and the per-fold checkpoints and state files."""
    recipe: Mapping[str, Any] = field(default_factory=dict)
    """What replaces the shipped recipe (keys of :data:`OVERRIDABLE`)."""
    folds: tuple[str, ...] | None = None
    """Only these folds (None: all of the protocol's)."""
    resume: bool = False
    """Continue the per-fold state files in ``out``."""
    seed: int = 0
    encoder_steps: int = 300
    plugins: PluginSet | None = None
    """The command's plugins, configured: each fold's pre-training is a run of theirs (default: none)."""
    device: str = "cpu"

    def fold_run(self, protocol: str, fold: str, name: str, state: Path) -> TrackedSpec:
        """How the pre-training of ``name`` on ``fold`` runs and is recorded, its state file ``state``."""
        return TrackedSpec(self.plugins, checkpoint=state, resume=self.resume, run_name=f"{protocol} {fold} {name}",
                           device=self.device,
                           tags={"command": "evaluate", "protocol": protocol, "fold": fold, "predictor": name})


def shipped_recipe(name: str) -> dict[str, Any]:
    """The recipe recorded in ``name``'s shipped checkpoint JSON (empty when none is shipped)."""
    path = CHECKPOINTS / f"{name}.json"
    if not path.is_file():
        return {}
    flat = json.loads(path.read_text())
    recipe: dict[str, Any] = {k: flat[k] for k in ("epochs", "stride", "mirror", "loss", "schedule", "reverse",
                                                   "average") if k in flat}
    if "schedule" not in flat and "--schedule constant" in str(flat.get("command", "")):
        recipe["schedule"] = "constant"  # a JSON without the field: its command says
    if "scales" in flat:
        recipe["scales"] = tuple(float(x) for x in str(flat["scales"]).split(",") if x)
    recipe["options"] = {k.split(".", 1)[1]: v for k, v in flat.items() if k.startswith("options.")}
    for key in ("lr", "weight_decay"):
        if f"train.{key}" in flat:
            recipe[key] = flat[f"train.{key}"]
    return recipe


def fold_spec(name: str, data: str, scenes: Sequence[str], val_scenes: Sequence[str],
              overrides: Mapping[str, Any] | None = None, seed: int = 0, encoder_steps: int = 300,
              default_epochs: int = 6) -> PretrainSpec:
    """The :class:`PretrainSpec` of one fold: the shipped recipe with ``overrides`` (keys of
    :data:`OVERRIDABLE`; ``options`` are merged name by name) applied."""
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(OVERRIDABLE))
    if unknown:
        raise ValueError(f"fold_spec: unknown recipe keys {unknown}")
    recipe = shipped_recipe(name)
    options = {**recipe.pop("options", {}), **dict(overrides.pop("options", {}) or {})}
    recipe.update(overrides)
    train = dataclasses.replace(PRETRAIN, **{k: recipe.pop(k) for k in ("lr", "weight_decay") if k in recipe})
    return PretrainSpec(name, data, tuple(scenes), tuple(val_scenes), int(recipe.pop("epochs", default_epochs)),
                        seed, train=train, encoder_steps=encoder_steps, options=tuple(sorted(options.items())),
                        **{k: (tuple(v) if k == "scales" else v) for k, v in recipe.items()})


def recipe_of(spec: PretrainSpec) -> dict[str, Any]:
    """The recipe part of ``spec`` (no data folder or scenes): what a protocol's JSON records."""
    return {k: v for k, v in spec.flat().items() if k not in ("predictor", "data", "scenes", "val_scenes")}
