"""A predictor against constant velocity on the standard ETH/UCY benchmark, paired.

    .venv/bin/python examples/eth_ucy_vs_cv.py FOLD PREDICTOR[=CHECKPOINT] ...

FOLD: one of eth, hotel, univ, zara1, zara2, or ``all`` (each fold, then the mean of the five);
``{fold}`` in CHECKPOINT is replaced by each fold's name, e.g. ``lstm_grid=eth_ucy/{fold}-lstm_grid.pt``
for the per-fold models of ``scl evaluate --protocol eth-ucy --out eth_ucy``.

The same test windows for the predictor and CV (scl_framework.experiments.eth_ucy_protocol), and the
same bootstrap draws of pedestrians for both (2000 resamples; the mean draws each fold's pedestrians
and averages the folds, as the benchmark's mean row): prints per predictor and fold the ADE/FDE of
both and the percent change of the mean with its 95 % interval (docs/eth-ucy/README.md).
"""
import json
import sys

import numpy as np
import torch

from scl_framework.core import registry
from scl_framework.experiments import eth_ucy_protocol as bench
from scl_framework.experiments.bootstrap import cluster_bootstrap_means
from scl_framework.sources.eth_ucy import DATA_DIR

RESAMPLES = 2000
torch.set_num_threads(1)
folds = list(bench.FOLDS) if sys.argv[1] == "all" else [sys.argv[1]]
cv = registry.create("predictors", "cv")


def change(ours: list[float], base: list[float], a: np.ndarray, b: np.ndarray) -> dict:
    model, reference = float(np.mean(ours)), float(np.mean(base))
    return {"model": model, "cv": reference, "change_pct": 100 * (model / reference - 1),
            "ci_pct": [float(x) for x in np.quantile(100 * (a / b - 1), [0.025, 0.975])]}


for spec in sys.argv[2:]:
    name, _, checkpoint = spec.partition("=")
    means = {"ade": ([], [], [], []), "fde": ([], [], [], [])}  # per fold: model, cv, replicates of both
    for index, fold in enumerate(folds):
        options = {"checkpoint": checkpoint.format(fold=fold)} if checkpoint else {}
        model = registry.create("predictors", name, options)
        windows = bench.benchmark_windows(DATA_DIR, bench.FOLDS[fold], model.feature_extractors())
        ours = bench.errors(bench.predicted_positions(model, windows), windows)
        base = bench.errors(bench.predicted_positions(cv, windows), windows)
        result = {}
        for column, metric in enumerate(("ade", "fde")):
            # the same seed: the same pedestrians drawn for both, a paired ratio per resample
            a = cluster_bootstrap_means([(ours[column], windows.clusters)], RESAMPLES, index)
            b = cluster_bootstrap_means([(base[column], windows.clusters)], RESAMPLES, index)
            result[metric] = change([ours[column].mean()], [base[column].mean()], a, b)
            for part, value in zip(means[metric], (ours[column].mean(), base[column].mean(), a, b)):
                part.append(value)
        print(json.dumps({"fold": fold, "predictor": spec, **result}), flush=True)
    if len(folds) > 1:
        print(json.dumps({"fold": "mean", "predictor": spec,
                          **{metric: change(m, c, np.mean(a, axis=0), np.mean(b, axis=0))
                             for metric, (m, c, a, b) in means.items()}}))
