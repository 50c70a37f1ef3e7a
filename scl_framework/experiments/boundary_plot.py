"""The task-free figure: the live error signal, the detector's boundaries and the true ones, on one time axis."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scl_framework.core.atomic import save_figure  # noqa: E402


def _smoothed(values: np.ndarray, width: int) -> np.ndarray:
    """Running mean over ``width`` windows, ignoring NaN (windows where no prediction completed)."""
    finite = np.isfinite(values)
    kernel = np.ones(width)
    total = np.convolve(np.where(finite, values, 0.0), kernel, mode="same")
    count = np.convolve(finite.astype(float), kernel, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


def plot_boundaries(signal: Any, true_boundaries: Sequence[float], path: str | Path, title: str = "",
                    labels: Sequence[str] = (), smooth_s: float = 2.0, threshold: float | None = None,
                    onsets: Sequence[float] = ()) -> Path:
    """Draw ``signal`` (a :class:`~scl_framework.drivers.task_free.Signal`): the live error per window
    (light) and its ``smooth_s`` running mean, constant velocity's on the same predictions (where the
    signal holds them: ``error-drift``'s baseline), adaptations without consolidation (ticks), detected
    boundaries (red; shaded back to ``onsets``, where each task was then ended) and true ones (black,
    dashed; ``labels``: the environments' names); a detector's own
    statistics (``signal.statistics``, e.g. input-shift's score) on a second axis, with ``threshold``."""
    time = np.asarray(signal.time, float)
    error = np.asarray(signal.error, float)
    fig, ax = plt.subplots(figsize=(9, 4.0))
    ax.plot(time, error, color="tab:blue", alpha=0.25, linewidth=0.6, label="live ADE per window")
    width = max(1, round(smooth_s / 0.2))
    ax.plot(time, _smoothed(error, width), color="tab:blue", linewidth=1.4, label=f"{smooth_s:g} s running mean")
    baseline = getattr(signal, "baseline_errors", None) or []
    if len(baseline) == len(time) and len(time):  # error-drift's baseline: constant velocity on the same predictions
        cv = np.array([np.mean(b) if len(b) else np.nan for b in baseline], float)
        ax.plot(time, _smoothed(cv, width), color="tab:gray", linewidth=1.0,
                label=f"constant velocity's ADE, {smooth_s:g} s running mean")
    top = np.nanmax(error) if np.isfinite(error).any() else 1.0
    for i, t in enumerate(true_boundaries):
        ax.axvline(t, color="black", linestyle="--", linewidth=1.2, label="true boundary" if i == 0 else None)
    detected = time[np.asarray(signal.boundary, bool)] if len(time) else []
    for i, t in enumerate(detected):
        ax.axvline(t, color="tab:red", linewidth=1.6, label="detected boundary" if i == 0 else None)
    for i, (onset, t) in enumerate(zip(onsets, detected)):
        if onset < t:
            ax.axvspan(onset, t, color="tab:red", alpha=0.12, linewidth=0,
                       label="back-dated to the onset" if i == 0 else None)
    if len(signal.adaptations):
        ax.plot(signal.adaptations, [top * 0.97] * len(signal.adaptations), "v", color="tab:green", markersize=4,
                label="adapted, not consolidated")
    statistics = getattr(signal, "statistics", None) or {}
    if statistics:  # a detector's own statistic (input-shift's score) on a second axis
        other = ax.twinx()
        for (name, values), color in zip(statistics.items(), ("tab:purple", "tab:orange", "tab:olive")):
            other.plot(time, np.asarray(values, float), color=color, linewidth=1.1, label=f"{name} statistic")
        if threshold is not None:
            other.axhline(threshold, color="tab:purple", linestyle=":", linewidth=1.0, label="its threshold")
        other.set_ylim(0, 1.02)
        other.set_ylabel("input-shift statistic (KS D)")
        handles, names = other.get_legend_handles_labels()
    starts = [0.0, *true_boundaries]
    for name, start in zip(labels, starts):
        ax.text(start + 1.0, top * 0.9, name, fontsize=9)
    ax.set_xlabel("stream time (s)")
    ax.set_ylabel("ADE (m)")
    ax.set_ylim(0, top * 1.02)
    ax.set_title(title, fontsize=10)
    first_handles, first_names = ax.get_legend_handles_labels()
    if statistics:
        first_handles, first_names = first_handles + handles, first_names + names
    ax.legend(first_handles, first_names, loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=7, ncol=4,
              frameon=False)
    fig.tight_layout()
    path = save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path
