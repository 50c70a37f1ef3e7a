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

    @property
    def name(self) -> str:
        density = "" if self.agents is None else f"-n{self.agents}"
        return f"{'>'.join(self.order)}|{self.method}{density}|s{self.seed}"

    @property
    def run_name(self) -> str:
        """``scl s0 square-obstacle-hall``: method and seed first, where a truncated column still shows them."""
        density = "" if self.agents is None else f" n{self.agents}"
        return f"{self.method}{density} s{self.seed} {'-'.join(self.order)}"

    def predictor_strategy(self, predictor: str) -> tuple[str, str]:
        """(predictor, strategy) of this cell, given the learned predictor's name."""
        return ("cv", "vanilla") if self.method == "cv" else (predictor, self.method)


def build_cells(orders: list[tuple[str, ...]], methods: list[str], seeds: int, agents: int | None = None
                ) -> list[Cell]:
    """Every (order, method, seed), learning methods first (the long cells start early)."""
    cells = [Cell(tuple(order), method, seed, agents) for seed in range(seeds) for order in orders
             for method in methods]
    return sorted(cells, key=lambda c: c.method == "cv")
