"""The paper's own numbers, and a table of ours beside them.

``PAPER_ROWS`` is the paper's Table orders-sim (means only; metres), copied
from ``scl_paper.tex``: per (order, method), forgotten and seq-end ADE / FDE.
:func:`comparison_markdown` writes, per order and method of a reproduction
that the paper also reports, our value, the paper's, and the difference, so
agreement and disagreement are read off one table instead of two; a paper figure outside our
95 % interval is marked ``†``. :func:`agreement` counts the ADE figures that agree with the paper's.
"""
from __future__ import annotations

from typing import Any, Sequence

from scl_framework.core.method_spec import parse_method
from scl_framework.experiments.tables import LABELS, figure, predictors_of

ORDER_KEYS = ("square,obstacle,hall", "obstacle,square,hall", "hall,obstacle,square", "obstacle,hall,square")

# (forgotten ADE, seq-end ADE, forgotten FDE, seq-end FDE) per order, in ORDER_KEYS' order
_TABLE: dict[str, tuple[tuple[float, float, float, float], ...]] = {
    "cv": ((0.00, 1.12, 0.00, 1.09), (0.00, 1.25, 0.00, 1.10), (0.00, 1.12, 0.00, 1.16), (0.00, 1.26, 0.00, 1.24)),
    "vanilla": ((0.12, 0.21, 0.31, 0.49), (0.10, 0.21, 0.27, 0.47), (0.20, 0.27, 0.51, 0.62),
                (0.18, 0.26, 0.52, 0.63)),
    "ewc": ((0.10, 0.19, 0.28, 0.46), (0.05, 0.17, 0.12, 0.37), (0.12, 0.22, 0.33, 0.51), (0.10, 0.21, 0.27, 0.48)),
    "coreset": ((0.03, 0.16, 0.09, 0.36), (0.05, 0.17, 0.12, 0.38), (0.03, 0.17, 0.08, 0.36),
                (0.04, 0.19, 0.12, 0.40)),
    "scl": ((0.02, 0.16, 0.07, 0.36), (0.01, 0.15, 0.04, 0.34), (0.03, 0.17, 0.07, 0.37), (0.04, 0.17, 0.08, 0.36)),
}
# the dense rows, SCL only: SCL-10 and SCL-20 (pedestrians per environment)
_DENSE: dict[int, tuple[tuple[float, float, float, float], ...]] = {
    10: ((0.00, 0.20, 0.00, 0.45), (0.01, 0.20, 0.03, 0.44), (0.00, 0.20, 0.01, 0.45), (0.01, 0.20, 0.01, 0.44)),
    20: ((0.04, 0.22, 0.10, 0.49), (0.02, 0.20, 0.05, 0.46), (0.04, 0.21, 0.08, 0.47), (0.03, 0.22, 0.06, 0.50)),
}
KEYS = ("forgotten_ade", "seq_end_ade", "forgotten_fde", "seq_end_fde")
AGREEMENT_TOLERANCE = 0.05
"""metres: a figure of ours within this of the paper's agrees with it (or the paper's inside our interval)."""

PAPER_ROWS: dict[tuple[str, str, int | None], dict[str, float]] = {
    **{(order, method, None): dict(zip(KEYS, values))
       for method, per_order in _TABLE.items() for order, values in zip(ORDER_KEYS, per_order)},
    **{(order, "scl", agents): dict(zip(KEYS, values))
       for agents, per_order in _DENSE.items() for order, values in zip(ORDER_KEYS, per_order)},
}
"""``PAPER_ROWS[(order, method, None)]["forgotten_ade"]`` etc. at the paper's default density, and
``PAPER_ROWS[(order, "scl", 10)]`` for its dense rows (SCL-10, SCL-20)."""


def paper_row(row: dict[str, Any], dense: int | None = None) -> dict[str, float] | None:
    """The paper's figures for ``row``'s order and method; a method with options is its strategy's
    (``ewc[fisher=task-gradient]`` is set beside the paper's EWC), or None where the paper has none."""
    return PAPER_ROWS.get((row["order"], parse_method(row["method"]).strategy, dense))


def comparison_markdown(rows: Sequence[dict[str, Any]], agents: int, dense: int | None = None) -> str:
    """Our row beside the paper's for every (order, method) both have (ours with its 95 % interval,
    where the row has one; ``†``: the paper's figure is outside it): rows of ``agents`` pedestrians, the
    paper's default-density rows, or with ``dense`` (a reproduction run with ``--agents 10`` or ``20``)
    its SCL-10 / SCL-20 rows."""
    head = ["order", "method"] + [f"{key.replace('_', ' ')} (ours / paper / diff)" for key in KEYS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    several = len(predictors_of(rows)) > 1
    outside_any = False
    for row in rows:
        paper = paper_row(row, dense)
        if paper is None or row["agents"] != agents:
            continue
        values = []
        for key in KEYS:
            sign = key.startswith("forgotten")
            ours = figure(row, key, sign) if f"{key}_ci" in row else (f"{row[key]:+.2f}" if sign else f"{row[key]:.2f}")
            interval = row.get(f"{key}_ci")
            outside = interval is not None and not interval[0] <= paper[key] <= interval[1]
            outside_any |= outside
            theirs = (f"{paper[key]:+.2f}" if sign else f"{paper[key]:.2f}") + ("†" if outside else "")
            values.append(f"{ours} / {theirs} / {row[key] - paper[key]:+.2f}")
        label = LABELS.get(row["method"], row["method"]) + (f"-{dense}" if dense else "")
        if several and row["method"] != "cv":
            label += f" ({row['predictor']})"
        lines.append("| " + " | ".join([row["order"].replace(",", " → "), label, *values]) + " |")
    if len(lines) == 2:
        return "No (order, method) of this reproduction is in the paper's table.\n"
    if outside_any:
        lines += ["", "† the paper's figure lies outside our 95 % interval."]
    agree, total = agreement(rows, agents, dense)
    lines += ["", f"{agree} of the {total} ADE figures (forgotten and seq. end) agree with the paper's: within "
                  f"{AGREEMENT_TOLERANCE:.2f} m of it, or the paper's inside our 95 % interval. CV is not counted."]
    return "\n".join(lines) + "\n"


def agreement(rows: Sequence[dict[str, Any]], agents: int, dense: int | None = None) -> tuple[int, int]:
    """(figures that agree, figures compared): forgotten and seq-end ADE of every learned method's row
    of ``agents`` pedestrians the paper also reports; a figure agrees within ``AGREEMENT_TOLERANCE`` of
    the paper's or with the paper's inside its 95 % interval."""
    agree = total = 0
    for row in rows:
        paper = paper_row(row, dense)
        if paper is None or row["agents"] != agents or row["method"] == "cv":
            continue
        for key in KEYS[:2]:
            low, high = row.get(f"{key}_ci") or (float("inf"), float("-inf"))
            total += 1
            agree += abs(row[key] - paper[key]) <= AGREEMENT_TOLERANCE + 1e-9 or low <= paper[key] <= high
    return agree, total
