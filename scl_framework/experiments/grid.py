"""The reproduction grid: task orders x methods x seeds, as independent cells.

A *method* is a row of the paper's table: ``cv`` is the constant-velocity
predictor (no learning, strategy ``vanilla``); every other method is a strategy
name (``+``-joined combinations allowed) applied to the learned predictor.
"""
from __future__ import annotations

from dataclasses import dataclass

ORDERS: tuple[tuple[str, ...], ...] = (
    ("square", "obstacle", "hall"),
    ("obstacle", "square", "hall"),
    ("hall", "obstacle", "square"),
    ("obstacle", "hall", "square"),
)
"""The four task orders of the paper's Table orders-sim, in its column order."""

METHODS: tuple[str, ...] = ("cv", "vanilla", "ewc", "coreset", "scl", "si", "si+coreset", "offline")
"""The table's rows: the paper's (CV, Vanilla, EWC, Coreset, SCL) and the project's additions."""

REFERENCE_METHOD = "scl"
"""The method the significance tests compare every baseline against."""


@dataclass(frozen=True)
class Cell:
    """One continual-learning sequence of the grid."""

    order: tuple[str, ...]
    method: str
    seed: int
    agents: int | None = None
    predictor: str | None = None
    """The learned predictor, on a grid with several (``--predictors``); None: the reproduction's one
    (the names of single-predictor cells stay as they were, so their stores resume)."""

    @property
    def name(self) -> str:
        density = "" if self.agents is None else f"-n{self.agents}"
        learned = "" if self.predictor is None else f"@{self.predictor}"
        return f"{'>'.join(self.order)}|{self.method}{learned}{density}|s{self.seed}"

    @property
    def run_name(self) -> str:
        """``scl s0 square-obstacle-hall``: method and seed first, where a truncated column still shows them."""
        density = "" if self.agents is None else f" n{self.agents}"
        learned = "" if self.predictor is None else f" {self.predictor}"
        return f"{self.method}{learned}{density} s{self.seed} {'-'.join(self.order)}"

    def predictor_strategy(self, predictor: str) -> tuple[str, str]:
        """(predictor, strategy) of this cell, given the reproduction's learned predictor's name."""
        return ("cv", "vanilla") if self.method == "cv" else (self.predictor or predictor, self.method)


def build_cells(orders: list[tuple[str, ...]], methods: list[str], seeds: int, agents: int | None = None,
                predictors: list[str] | None = None) -> list[Cell]:
    """Every (order, method, seed), and with several ``predictors`` every learned method once per
    predictor (``cv`` learns nothing: once); learning methods first (the long cells start early)."""
    axis: list[str | None] = list(predictors) if predictors and len(predictors) > 1 else [None]
    cells = [Cell(tuple(order), method, seed, agents, predictor) for seed in range(seeds) for order in orders
             for method in methods for predictor in (axis if method != "cv" else [None])]
    return sorted(cells, key=lambda c: c.method == "cv")
