"""95 % confidence intervals that respect the data: a bootstrap over whole tracks (and seeds).

The windows of one pedestrian overlap (29 of 30 steps at stride 1) and their
errors move together, so resampling windows as if independent gives intervals
far too narrow. :func:`cluster_bootstrap_ci` resamples *clusters* (a track on
one validation set) with replacement, and, where a figure pools several seeds,
first the seeds and then the clusters within each drawn seed (a two-stage
bootstrap: seeds differ in their data and their training). The statistic is
the pooled mean over the drawn windows, so each track weighs by its number of
windows as in the point estimate. Percentile interval, a fixed generator seed
(the same outputs on every rendering, ``--report-only`` included).

scipy's ``bootstrap`` resamples observations of one or several independent
samples, not clusters within strata; this is the same percentile method on
cluster sums, vectorised with numpy.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

CONFIDENCE = 0.95
RESAMPLES = 2000


def cluster_sums(values: np.ndarray, clusters: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per cluster label: (sum of the values, number of values), in label order."""
    _, inverse = np.unique(clusters, return_inverse=True, axis=0 if clusters.ndim > 1 else None)
    inverse = inverse.reshape(-1)
    sums = np.bincount(inverse, weights=values.astype(np.float64))
    counts = np.bincount(inverse).astype(np.float64)
    return sums, counts


def cluster_bootstrap_ci(groups: Sequence[tuple[np.ndarray, np.ndarray]], confidence: float = CONFIDENCE,
                         resamples: int = RESAMPLES, seed: int = 0) -> tuple[float, float]:
    """Percentile interval of the pooled mean of ``groups``: one ``(values [n], clusters [n] or [n, k])``
    per seed; seeds are resampled when there are several, then whole clusters within each drawn seed."""
    parts = [cluster_sums(np.asarray(v, float), np.asarray(c)) for v, c in groups if len(v)]
    if not parts:
        return 0.0, 0.0
    rng = np.random.default_rng(seed)
    total, count = np.zeros(resamples), np.zeros(resamples)
    picks = rng.integers(0, len(parts), (resamples, len(parts))) if len(parts) > 1 else \
        np.zeros((resamples, 1), np.int64)
    for slot in range(picks.shape[1]):
        for index, (sums, counts) in enumerate(parts):
            chosen = np.flatnonzero(picks[:, slot] == index)
            if chosen.size == 0:
                continue
            draws = rng.integers(0, len(sums), (chosen.size, len(sums)))
            total[chosen] += sums[draws].sum(1)
            count[chosen] += counts[draws].sum(1)
    means = total / count
    tail = (1 - confidence) / 2
    low, high = np.quantile(means, [tail, 1 - tail])
    return float(low), float(high)
