"""A predictor against constant velocity on one fold of the standard ETH/UCY benchmark, paired.

    .venv/bin/python examples/eth_ucy_vs_cv.py FOLD PREDICTOR[=CHECKPOINT] ...

The same test windows for the predictor and CV (scl_framework.experiments.eth_ucy_protocol), and the
same bootstrap draws of pedestrians for both (2000 resamples): prints per predictor the ADE/FDE of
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

torch.set_num_threads(1)
fold = sys.argv[1]
cv = registry.create("predictors", "cv")
for spec in sys.argv[2:]:
    name, _, checkpoint = spec.partition("=")
    model = registry.create("predictors", name, {"checkpoint": checkpoint} if checkpoint else {})
    windows = bench.benchmark_windows(DATA_DIR, bench.FOLDS[fold], model.feature_extractors())
    ours = bench.errors(bench.predicted_positions(model, windows), windows)
    base = bench.errors(bench.predicted_positions(cv, windows), windows)
    result = {}
    for index, metric in enumerate(("ade", "fde")):
        # the same seed: the same pedestrians drawn for both, a paired ratio per resample
        a = cluster_bootstrap_means([(ours[index], windows.clusters)], 2000, 0)
        b = cluster_bootstrap_means([(base[index], windows.clusters)], 2000, 0)
        result[metric] = {"model": float(ours[index].mean()), "cv": float(base[index].mean()),
                          "change_pct": float(100 * (ours[index].mean() / base[index].mean() - 1)),
                          "ci_pct": [float(x) for x in np.quantile(100 * (a / b - 1), [0.025, 0.975])]}
    print(json.dumps({"fold": fold, "predictor": spec, **result}))
