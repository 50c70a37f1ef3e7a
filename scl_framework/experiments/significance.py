"""Significance tests of the reference method against each baseline: the paper's, and one to believe.

- ``p``: the paper's two-sided Mann-Whitney U test on the pooled per-window
  errors after the last task. It treats every window as an independent
  sample, but windows of one pedestrian share most of their steps, so its
  p-values are too small (duplicating every window makes them smaller still).
- ``p_paired`` (the default reading): every method is evaluated on the same
  validation windows, so the comparison is paired. Per track (a pedestrian on
  one seed's validation set; on every seed's, for recorded data the seeds
  share) the mean error of each method; a two-sided
  Wilcoxon signed-rank test on the per-track differences; Holm's correction
  over the tests of each order (``p_paired_raw``: uncorrected). Tracks, not
  windows, are the samples: duplicating windows leaves it unchanged.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy.stats import mannwhitneyu, wilcoxon


def mann_whitney(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided Mann-Whitney U p-value of two pooled samples (None when one is empty)."""
    if not (a.size and b.size):
        return None
    return float(mannwhitneyu(a, b, alternative="two-sided").pvalue)


def track_means(values: np.ndarray, keys: np.ndarray) -> dict[tuple, float]:
    """Mean of ``values`` per track key (rows of ``keys`` [n, k])."""
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    means = np.bincount(inverse, weights=values) / np.bincount(inverse)
    return {tuple(key.tolist()): float(m) for key, m in zip(unique, means)}


def paired_tracks(a: np.ndarray, a_keys: np.ndarray, b: np.ndarray, b_keys: np.ndarray
                  ) -> tuple[float | None, int]:
    """Two-sided Wilcoxon signed-rank p-value of the per-track mean differences of the tracks both
    have, and their number (p None without a track; 1.0 when every difference is zero)."""
    if not (a.size and b.size):
        return None, 0
    mean_a, mean_b = track_means(a, a_keys), track_means(b, b_keys)
    shared = sorted(set(mean_a) & set(mean_b))
    differences = np.array([mean_a[k] - mean_b[k] for k in shared])
    if differences.size == 0:
        return None, 0
    if np.all(differences == 0):
        return 1.0, len(shared)
    return float(wilcoxon(differences, alternative="two-sided").pvalue), len(shared)


def holm(pvalues: Sequence[float | None]) -> list[float | None]:
    """Holm-Bonferroni adjusted p-values (step-down, monotone, capped at 1); None stays None."""
    present = [(p, i) for i, p in enumerate(pvalues) if p is not None and not math.isnan(p)]
    adjusted: list[float | None] = [None] * len(pvalues)
    running = 0.0
    for rank, (p, i) in enumerate(sorted(present)):
        running = max(running, min(1.0, (len(present) - rank) * p))
        adjusted[i] = running
    return adjusted
