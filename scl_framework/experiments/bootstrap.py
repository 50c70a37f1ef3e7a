"""95 % confidence intervals that respect the data: a bootstrap over whole tracks (and seeds).

The windows of one pedestrian overlap (29 of 30 steps at stride 1) and their
errors move together, so resampling windows as if independent gives intervals
far too narrow. :func:`cluster_bootstrap_ci` resamples *clusters* (a track on
one validation set) with replacement, and, where a figure pools several seeds,
the seeds too: each resample weighs every window by (its seed's draw count) x
(its cluster's draw count), and the statistic is the weighted mean (so each
track weighs by its number of windows, as in the point estimate). A cluster
seen in one seed only (simulated data: each seed its own streams) is drawn
among that seed's clusters, nested in it; a cluster seen in several seeds
(recorded data: the same pedestrians whatever the seed) is drawn once for all
of them, crossed with the seeds, so the same tracks are not counted as new
evidence once per seed. Percentile interval, a fixed generator seed (the same
outputs on every rendering, ``--report-only`` included).

scipy's ``bootstrap`` resamples observations of independent samples, not
nested or crossed clusters; this is the same percentile method on weighted
cluster sums, vectorised with numpy.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

CONFIDENCE = 0.95
RESAMPLES = 2000


def cluster_bootstrap_ci(groups: Sequence[tuple[np.ndarray, np.ndarray]], confidence: float = CONFIDENCE,
                         resamples: int = RESAMPLES, seed: int = 0) -> tuple[float, float]:
    """Percentile interval of the pooled mean of ``groups``: one ``(values [n], cluster keys [n] or
    [n, k])`` per seed. Keys equal across seeds are one cluster, shared by those seeds (module docstring)."""
    return _percentiles(cluster_bootstrap_means(groups, resamples, seed), confidence)


def difference_ci(groups_a: Sequence[tuple[np.ndarray, np.ndarray]], groups_b: Sequence[tuple[np.ndarray, np.ndarray]],
                  confidence: float = CONFIDENCE, resamples: int = RESAMPLES, seed: int = 0) -> tuple[float, float]:
    """Percentile interval of (pooled mean of ``groups_a``) - (that of ``groups_b``) for two
    *independent* samples (separate simulations: no track or seed in common), each resampled as in
    :func:`cluster_bootstrap_ci`."""
    a = cluster_bootstrap_means(groups_a, resamples, seed)
    b = cluster_bootstrap_means(groups_b, resamples, seed + 1)
    if a.size == 0 or b.size == 0:
        return 0.0, 0.0
    n = min(a.size, b.size)
    return _percentiles(a[:n] - b[:n], confidence)


def _percentiles(means: np.ndarray, confidence: float) -> tuple[float, float]:
    if means.size == 0:
        return 0.0, 0.0
    tail = (1 - confidence) / 2
    low, high = np.quantile(means, [tail, 1 - tail])
    return float(low), float(high)


def cluster_bootstrap_means(groups: Sequence[tuple[np.ndarray, np.ndarray]], resamples: int = RESAMPLES,
                            seed: int = 0) -> np.ndarray:
    """The ``resamples`` bootstrap replicates of the pooled mean behind :func:`cluster_bootstrap_ci`
    (empty without values)."""
    parts = [(np.asarray(v, np.float64), np.asarray(c).reshape(len(v), -1), s)
             for s, (v, c) in enumerate(groups) if len(v)]
    if not parts:
        return np.zeros(0)
    values = np.concatenate([v for v, _, _ in parts])
    keys = np.concatenate([c for _, c, _ in parts]).astype(np.int64)
    seeds = np.concatenate([np.full(len(v), s) for v, _, s in parts])
    _, cluster = np.unique(keys, axis=0, return_inverse=True)
    cluster = cluster.reshape(-1)
    _, seed_index = np.unique(seeds, return_inverse=True)
    n_seeds, n_clusters = int(seed_index.max()) + 1, int(cluster.max()) + 1
    # (seed, cluster) cells: their sums and counts, the unit the weights multiply
    pair = seed_index.reshape(-1) * n_clusters + cluster
    cells, inverse = np.unique(pair, return_inverse=True)
    sums = np.bincount(inverse.reshape(-1), weights=values)
    counts = np.bincount(inverse.reshape(-1)).astype(np.float64)
    cell_seed, cell_cluster = cells // n_clusters, cells % n_clusters
    # a cluster's stratum: its seed if only one seed has it, else one shared stratum per set of seeds
    owners: dict[int, set[int]] = {}
    for s, c in zip(cell_seed.tolist(), cell_cluster.tolist()):
        owners.setdefault(c, set()).add(s)
    strata: dict[frozenset[int], list[int]] = {}
    for c, seen in owners.items():
        strata.setdefault(frozenset(seen), []).append(c)
    rng = np.random.default_rng(seed)
    cluster_weight = np.zeros((resamples, n_clusters))
    for members in strata.values():
        cluster_weight[:, members] = rng.multinomial(len(members), np.full(len(members), 1 / len(members)), resamples)
    seed_weight = np.ones((resamples, n_seeds)) if n_seeds == 1 else \
        rng.multinomial(n_seeds, np.full(n_seeds, 1 / n_seeds), resamples).astype(np.float64)
    weight = seed_weight[:, cell_seed] * cluster_weight[:, cell_cluster]  # [resamples, cells]
    total = weight @ counts
    return (weight @ sums)[total > 0] / total[total > 0]
