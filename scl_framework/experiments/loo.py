"""Leave-one-scene-out on ETH/UCY: for each of the five standard scenes, train on the others, test on it.

The common benchmark protocol (data README): ETH, HOTEL, UNIV (the students and
uni_examples files), ZARA1, ZARA2. ZARA3 is never a test scene of the protocol,
so it is every fold's validation scene (model selection per epoch) and is never
trained on. Each learned predictor is pre-trained per fold with
:func:`~scl_framework.drivers.pretraining.pretrain_tracked` (its state file in
the output folder: a killed run continues with ``resume``), then every
predictor is evaluated on the fold's test files at 3 s. These per-fold models
are separate from the shipped checkpoints.

Each row has 95 % intervals from a bootstrap over the test scene's pedestrians (overlapping windows
of one pedestrian are not independent), and each learned predictor its change against constant
velocity on the same windows with the same bootstrap draws (``ade_vs_cv``, ``ade_vs_cv_ci``, ...,
relative); the mean of the scenes gets both from the folds' averaged replicates, as
``--protocol eth-ucy`` does.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from scl_framework.core.atomic import write_atomic
from scl_framework.core import registry, schema
from scl_framework.drivers.pretraining import pretrain_tracked, save_pretrained
from scl_framework.experiments.eth_ucy_protocol import averaged_replicates, interval, learned, mean_row, summarise
from scl_framework.experiments.recipe import ProtocolSpec, fold_spec, recipe_of
from scl_framework.learning.metrics import evaluate
from scl_framework.pipeline.scenes import scene_examples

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


def run_loo(predictors: Sequence[str], data: str, spec: ProtocolSpec, eval_stride: int = 5) -> list[dict]:
    """One row per (fold, predictor): ADE/FDE on the fold's test files; writes ``spec.out/loo.json``
    (rows so far, after every fold: a partial table survives a kill) and per-fold checkpoints.
    Learned predictors train with the shipped recipe (:mod:`~scl_framework.experiments.recipe`),
    ``spec.recipe`` replacing its parts; each row names its recipe."""
    out, seed = Path(spec.out), spec.seed
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    replicates: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    folds = spec.folds or tuple(FOLDS)
    for fold in folds:
        cv_clusters = None  # the windows' (scene, pedestrian) keys of the fold's CV row, for the paired change
        for name in predictors:
            if learned(name):
                fold_recipe = fold_spec(name, data, fold_scenes(fold), VALIDATION, spec.recipe, seed,
                                        spec.encoder_steps)
                model, outcome = pretrain_tracked(fold_recipe, spec.fold_run(
                    "loo", fold, name, out / f"{fold.lower()}-{name}.state.pt"))
                save_pretrained(model, out / f"{fold.lower()}-{name}.pt", fold=fold, best_epoch=outcome.best_epoch)
                model.to(spec.device)
                best = outcome.best
            else:
                model, best, fold_recipe = registry.create("predictors", name).to(spec.device), None, None
            examples, counts = scene_examples(data, FOLDS[fold], model.feature_extractors(), eval_stride)
            result = evaluate(model, examples)
            clusters = torch.stack([examples.get(schema.META_TASK), examples.get(schema.META_AGENT)], -1).numpy()
            row, ade_reps, fde_reps = summarise(name, fold, 1, result.ade.cpu().numpy(), result.fde.cpu().numpy(),
                                                clusters, seed)
            replicates[fold, name] = (ade_reps, fde_reps)
            if name == "cv":
                cv_clusters = clusters
            elif cv_clusters is not None and np.array_equal(clusters, cv_clusters):
                row |= _versus(row, next(r for r in rows if r["fold"] == fold and r["predictor"] == "cv"),
                               replicates[fold, name], replicates[fold, "cv"])
            rows.append({**result.summary(), **row, "counts": counts,
                         "val_ade": best.val_ade if best else None, "best_epoch": best.epoch if best else None,
                         "recipe": recipe_of(fold_recipe) if fold_recipe else None})
            write_atomic(out / "loo.json", json.dumps(rows, indent=1))
    rows += mean_rows(rows, replicates, folds)
    write_atomic(out / "loo.json", json.dumps(rows, indent=1))
    write_atomic(out / "loo.md", loo_markdown(rows))
    return rows


def _versus(row: dict, cv: dict, reps: tuple[np.ndarray, np.ndarray], cv_reps: tuple[np.ndarray, np.ndarray]
            ) -> dict[str, Any]:
    """The relative change against constant velocity of ``row`` (same windows, same draws)."""
    out: dict[str, Any] = {}
    for index, key in enumerate(("ade", "fde")):
        n = min(len(reps[index]), len(cv_reps[index]))
        out[f"{key}_vs_cv"] = row[key] / cv[key] - 1
        out[f"{key}_vs_cv_ci"] = interval(reps[index][:n] / cv_reps[index][:n] - 1)
    return out


def mean_rows(rows: Sequence[dict], replicates: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]],
              folds: Sequence[str]) -> list[dict]:
    """Per predictor with every fold: the mean of the scenes, its interval from the folds' averaged
    replicates and, beside CV, its paired change."""
    means: dict[str, dict] = {}
    averaged: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name in dict.fromkeys(r["predictor"] for r in rows if r["fold"] in folds):
        done = [r for r in rows if r["predictor"] == name and r["fold"] in folds]
        if len(done) != len(folds) or len(folds) < 2:
            continue
        reps = [replicates[f, name] for f in folds]
        means[name] = mean_row(name, 1, done, reps)
        averaged[name] = averaged_replicates(reps)
    for name, row in means.items():
        if name != "cv" and "cv" in means and all("ade_vs_cv" in r for r in rows
                                                    if r["predictor"] == name and r["fold"] in folds):
            row |= _versus(row, means["cv"], averaged[name], averaged["cv"])
    return [{**row, "fold": "mean of scenes"} for row in means.values()]


def _figure(row: dict) -> str:
    text = f"{row['ade']:.3f} / {row['fde']:.3f}"
    if "ade_ci" in row:
        text += f" [{row['ade_ci'][0]:.2f}-{row['ade_ci'][1]:.2f} / {row['fde_ci'][0]:.2f}-{row['fde_ci'][1]:.2f}]"
    return text


def _change(row: dict) -> str:
    if "ade_vs_cv" not in row:
        return "–"
    return " / ".join(f"{100 * row[f'{k}_vs_cv']:+.1f} % [{100 * row[f'{k}_vs_cv_ci'][0]:+.1f}, "
                      f"{100 * row[f'{k}_vs_cv_ci'][1]:+.1f}]" for k in ("ade", "fde"))


def loo_markdown(rows: Sequence[dict]) -> str:
    """Scenes as rows, predictors as columns (ADE / FDE, metres [95 % intervals over pedestrians]),
    the mean of the scenes where a predictor has every fold, then each learned predictor against CV."""
    predictors = list(dict.fromkeys(r["predictor"] for r in rows))
    folds = list(dict.fromkeys(r["fold"] for r in rows if r["fold"] != "mean of scenes"))
    cell = {(r["fold"], r["predictor"]): r for r in rows}
    lines = ["ADE / FDE in metres at 3 s [95 % bootstrap interval over the test scene's pedestrians].", "",
             "| scene | windows | " + " | ".join(f"{p} ADE / FDE" for p in predictors) + " |",
             "|---|---:|" + "---:|" * len(predictors)]
    for fold in folds:
        n = next(cell[fold, p]["n"] for p in predictors if (fold, p) in cell)
        lines.append(f"| {fold} | {n} | " + " | ".join(
            _figure(cell[fold, p]) if (fold, p) in cell else "–" for p in predictors) + " |")
    if any(r["fold"] == "mean of scenes" for r in rows):
        lines.append("| mean of scenes | | " + " | ".join(
            _figure(cell["mean of scenes", p]) if ("mean of scenes", p) in cell else "–" for p in predictors) + " |")
    against = [p for p in predictors if any("ade_vs_cv" in r for r in rows if r["predictor"] == p)]
    if against:
        lines += ["", "Against constant velocity, paired (the same windows and bootstrap draws): ADE / FDE change "
                  "[95 % interval].", "", "| scene | " + " | ".join(against) + " |", "|---|" + "---|" * len(against)]
        for fold in [*folds, "mean of scenes"]:
            if any((fold, p) in cell for p in against):
                lines.append(f"| {fold} | " + " | ".join(_change(cell[fold, p]) if (fold, p) in cell else "–"
                                                        for p in against) + " |")
    return "\n".join(lines) + "\n"
