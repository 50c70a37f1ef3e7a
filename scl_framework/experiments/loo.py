"""Leave-one-scene-out on ETH/UCY: for each of the five standard scenes, train on the others, test on it.

The common benchmark protocol (data README): ETH, HOTEL, UNIV (the students and
uni_examples files), ZARA1, ZARA2. ZARA3 is never a test scene of the protocol,
so it is every fold's validation scene (model selection per epoch) and is never
trained on. Each learned predictor is pre-trained per fold with
:func:`~scl_framework.drivers.pretraining.pretrain_tracked` (its state file in
the output folder: a killed run continues with ``resume``), then every
predictor is evaluated on the fold's test files at 3 s. These per-fold models
are separate from the shipped checkpoints.
"""
from __future__ import annotations

import inspect
import json
from pathlib import Path
from typing import Sequence

from scl_framework.core import registry
from scl_framework.drivers.pretraining import evaluate_scenes, pretrain_tracked, save_pretrained
from scl_framework.experiments.recipe import fold_spec, recipe_of

FOLDS: dict[str, tuple[str, ...]] = {
    "ETH": ("biwi_eth",),
    "HOTEL": ("biwi_hotel",),
    "UNIV": ("students001", "students003", "uni_examples"),
    "ZARA1": ("crowds_zara01",),
    "ZARA2": ("crowds_zara02",),
}
VALIDATION = ("crowds_zara03",)


def fold_scenes(held_out: str) -> tuple[str, ...]:
    """The training files of the fold that tests on ``held_out``."""
    return tuple(s for name, scenes in FOLDS.items() if name != held_out for s in scenes)


def run_loo(predictors: Sequence[str], data: str, out: str | Path, epochs: int | None = None, seed: int = 0,
            stride: int | None = None, eval_stride: int = 5, resume: bool = False, plugins: Sequence = (),
            plugin_options: dict | None = None, folds: Sequence[str] = tuple(FOLDS),
            encoder_steps: int = 300, device: str = "cpu", recipe: dict | None = None) -> list[dict]:
    """One row per (fold, predictor): ADE/FDE on the fold's test files; writes ``out/loo.json``
    (rows so far, after every fold: a partial table survives a kill) and per-fold checkpoints.
    Learned predictors train with the shipped recipe (:mod:`~scl_framework.experiments.recipe`),
    ``recipe`` (and ``epochs``/``stride`` when given) replacing its parts; each row names its recipe."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for fold in folds:
        for name in predictors:
            if _learned(name):
                state = out / f"{fold.lower()}-{name}.state.pt"
                given = {**(recipe or {}), **{k: v for k, v in (("epochs", epochs), ("stride", stride))
                                              if v is not None}}
                spec = fold_spec(name, data, fold_scenes(fold), VALIDATION, given, seed, encoder_steps)
                model, outcome = pretrain_tracked(spec, plugins, plugin_options, device, state, resume,
                                                  f"loo {fold} {name}", {"command": "evaluate", "protocol": "loo",
                                                                         "fold": fold, "predictor": name})
                save_pretrained(model, out / f"{fold.lower()}-{name}.pt", fold=fold, best_epoch=outcome.best_epoch)
                model.to(device)
                best = outcome.best
            else:
                model, best, spec = registry.create("predictors", name).to(device), None, None
            result, counts = evaluate_scenes(model, data, FOLDS[fold], eval_stride)
            rows.append({"fold": fold, "predictor": name, **result.summary(), "counts": counts,
                         "val_ade": best.val_ade if best else None, "best_epoch": best.epoch if best else None,
                         "recipe": recipe_of(spec) if spec else None})
            (out / "loo.json").write_text(json.dumps(rows, indent=1))
    (out / "loo.md").write_text(loo_markdown(rows))
    return rows


def _learned(name: str) -> bool:
    """Pre-trainable: the constructor takes a ``checkpoint`` and the class can ``save`` one."""
    factory = registry.get("predictors", name)
    return "checkpoint" in inspect.signature(factory).parameters and callable(getattr(factory, "save", None))


def loo_markdown(rows: Sequence[dict]) -> str:
    """Scenes as rows, predictors as columns (ADE / FDE, metres), with the mean over the folds."""
    predictors = list(dict.fromkeys(r["predictor"] for r in rows))
    folds = list(dict.fromkeys(r["fold"] for r in rows))
    cell = {(r["fold"], r["predictor"]): r for r in rows}
    lines = ["| scene | windows | " + " | ".join(f"{p} ADE / FDE" for p in predictors) + " |",
             "|---|---:|" + "---:|" * len(predictors)]
    for fold in folds:
        n = next(cell[fold, p]["n"] for p in predictors if (fold, p) in cell)
        lines.append(f"| {fold} | {n} | " + " | ".join(
            f"{cell[fold, p]['ade']:.3f} / {cell[fold, p]['fde']:.3f}" if (fold, p) in cell else "–"
            for p in predictors) + " |")
    means = []
    for p in predictors:
        done = [cell[f, p] for f in folds if (f, p) in cell]
        means.append(f"{sum(r['ade'] for r in done) / len(done):.3f} / {sum(r['fde'] for r in done) / len(done):.3f}"
                     if len(done) == len(folds) else "–")
    lines.append("| mean of scenes | | " + " | ".join(means) + " |")
    return "\n".join(lines) + "\n"
