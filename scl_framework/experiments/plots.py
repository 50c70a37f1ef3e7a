"""The reproduction's figures: the square task's error along its sequence, and predicted trajectories.

The paper's square figure draws "the offline trained model" as a constant
line and says online methods beat it on square "due to overfitting", while its
conclusion calls offline models those "with full access to pedestrian data in
all considered environments". Here the constant *offline* line is the
``offline`` method's model at the end of the sequence (joint training on all
data of every task), and the pre-trained starting model is drawn as a second
constant line, so both readings are on the figure.
"""
from __future__ import annotations

from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from scl_framework.core.atomic import save_figure  # noqa: E402
from scl_framework.experiments.cell import CellResult  # noqa: E402
from scl_framework.experiments.grid import METHODS  # noqa: E402
from scl_framework.experiments.tables import LABELS  # noqa: E402


SQUARE_ORDER = ("square", "obstacle", "hall")


def figure_order(orders: Sequence[Sequence[str]]) -> tuple[str, ...]:
    """The order of the figures: square -> obstacle -> hall when it runs, else the first order."""
    orders = [tuple(o) for o in orders]
    return SQUARE_ORDER if SQUARE_ORDER in orders else orders[0]


def square_curve(cells: Sequence[CellResult], path: str) -> None:
    """ADE (top) and FDE (bottom) on the first task's validation set after every evaluation step."""
    order = figure_order(list(dict.fromkeys(c.cell.order for c in cells)))
    chosen = [c for c in cells if c.cell.order == order and c.cell.agents is None] or \
        [c for c in cells if c.cell.order == order]
    env = chosen[0].result["tasks"][0]
    keys = sorted({(c.cell.method, c.cell.predictor) for c in chosen},
                  key=lambda k: (METHODS.index(k[0]) if k[0] in METHODS else 99, str(k[1])))
    predictors = list(dict.fromkeys(c.cell.predictor for c in chosen if c.cell.method != "cv"))
    several = len(predictors) > 1  # a grid of several predictors (--predictors): one line per method and predictor
    learned = [c for c in chosen if c.cell.method not in ("cv", "offline")]
    reference = learned[0] if learned else chosen[0]
    steps = np.array(reference.result["curve"]["step"])
    tasks = np.array(reference.result["curve"]["task"])
    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for ax, metric in zip(axes, ("ade", "fde")):
        for method, predictor in keys:
            curves = np.array([c.result["curve"][metric][env] for c in chosen
                               if (c.cell.method, c.cell.predictor) == (method, predictor)])
            mean = curves.mean(0)
            label = LABELS.get(method, method) + (f" ({predictor})" if several and method != "cv" else "")
            if method == "offline":
                ax.axhline(mean[-1], color="black", linestyle="--",
                           label="offline (joint, all tasks)" + (f" ({predictor})" if several else ""))
            elif len(mean) == len(steps):
                ax.plot(steps, mean, marker=".", label=label)
            else:  # a predictor that does not learn: evaluated only after each task
                ax.axhline(mean[-1], linestyle="-.", color="grey", label=label)
        for predictor in (predictors if several else [None]):
            starts = [c.result["curve"][metric][env][0] for c in learned if not several or c.cell.predictor == predictor]
            if starts:
                ax.axhline(np.mean(starts), color="tab:gray", linestyle=":",
                           label="pre-trained (start)" + (f" ({predictor})" if several else ""))
        for t in range(len(order) - 1):
            ends = steps[tasks == t]
            if ends.size:
                ax.axvline(ends.max(), color="lightgrey", linewidth=1)
        ax.set_ylabel(f"{metric.upper()} on {env} (m)")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{env} validation set along {' → '.join(order)}")
    axes[-1].set_xlabel("optimiser step (vertical lines: task boundaries)")
    axes[0].legend(fontsize=8, ncol=2)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def trajectories(cells: Sequence[CellResult], path: str, methods: Sequence[str] = ("vanilla", "scl")) -> None:
    """Past, true future and predictions (pre-trained, CV and ``methods`` at the sequence end)."""
    with_paths = {c.cell.method: c for c in cells if c.trajectories}
    if not with_paths:
        return
    any_cell = next((c for m, c in with_paths.items() if m != "cv"), next(iter(with_paths.values())))
    past, truth = any_cell.trajectories["past"], any_cell.trajectories["truth"]
    count = len(past)
    fig, axes = plt.subplots(1, count, figsize=(3.2 * count, 3.4), squeeze=False)
    for k, ax in enumerate(axes[0]):
        ax.plot(past[k, :, 0], past[k, :, 1], "k.-", markersize=3, label="past")
        ax.plot(truth[k, :, 0], truth[k, :, 1], "k-", linewidth=2, label="truth")
        if "start" in any_cell.trajectories and any_cell.cell.method != "cv":
            start = any_cell.trajectories["start"]
            ax.plot(start[k, :, 0], start[k, :, 1], ":", color="tab:gray", label="pre-trained")
        for method in ("cv", *methods):
            if method in with_paths:
                pred = with_paths[method].trajectories["pred"]
                ax.plot(pred[k, :, 0], pred[k, :, 1], "--", label=LABELS.get(method, method))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"example {k + 1}", fontsize=9)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"{any_cell.result['tasks'][0]} validation examples after {' → '.join(any_cell.cell.order)} "
                 f"(seed 0)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)
