"""The paper's story on one task order, as a table and as a paragraph generated from the numbers.

The story of the paper's Figure on square: the first environment's error drops
while it is learned (below the pre-trained model's and below constant
velocity's), then rises again while the later environments are learned —
much for Vanilla, little for SCL. :func:`first_task_story` extracts, for every
method of one order, the first task's error before learning (the pre-trained
model), right after learning it and after the last task, beside the
method's forgotten and sequence-end errors; :func:`story_markdown` prints
them and :func:`reading` says in words what they show, and where they do not
show it.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.grid import METHODS
from scl_framework.experiments.tables import LABELS


def first_task_story(cells: Sequence[CellResult], order: Sequence[str]) -> list[dict[str, Any]]:
    """Per method of ``order`` (the table's method order), means over seeds of the first task's ADE
    before learning, right after learning it and after the last task, and of forgotten / seq-end ADE."""
    by_method: dict[str, list[CellResult]] = {}
    for cell in cells:
        if tuple(cell.cell.order) == tuple(order):
            by_method.setdefault(cell.cell.method, []).append(cell)
    known = [m for m in METHODS if m in by_method] + sorted(m for m in by_method if m not in METHODS)
    story = []
    for method in known:
        results = [c.result for c in by_method[method]]
        story.append({
            "method": method, "seeds": len(results),
            "pretrained": float(np.mean([r["before_ade"][0] for r in results])),
            "learned": float(np.mean([r["ade"][0][0] for r in results])),
            "end": float(np.mean([r["ade"][-1][0] for r in results])),
            "forgotten_ade": float(np.mean([r["forgotten_ade"] for r in results])),
            "seq_end_ade": float(np.mean([r["seq_end_ade"] for r in results])),
        })
    return story


def story_markdown(story: Sequence[dict[str, Any]], order: Sequence[str]) -> str:
    """The story as a Markdown table (ADE in metres)."""
    first = order[0]
    lines = [f"ADE (m) on {first} along {' → '.join(order)}, mean over seeds:", "",
             f"| method | {first}: pre-trained | {first}: after learning it | {first}: after {order[-1]} "
             "| forgotten ADE | seq-end ADE |", "|---|---|---|---|---|---|"]
    for row in story:
        lines.append(f"| {LABELS.get(row['method'], row['method'])} | {row['pretrained']:.3f} | {row['learned']:.3f} "
                     f"| {row['end']:.3f} | {row['forgotten_ade']:+.3f} | {row['seq_end_ade']:.3f} |")
    return "\n".join(lines) + "\n"


def reading(story: Sequence[dict[str, Any]], order: Sequence[str]) -> str:
    """One paragraph that says what the numbers show: whether learning helped on the first task,
    whether Vanilla forgot more than SCL, and which method ended best (or that it did not)."""
    rows = {row["method"]: row for row in story}
    learned = [row for row in story if row["method"] != "cv"]
    if not learned:
        return "No learned method ran: there is nothing to read."
    first, sentences = order[0], []
    cv = rows.get("cv")
    pretrained = learned[0]["pretrained"]
    below = [row for row in learned if row["learned"] < pretrained and (cv is None or row["learned"] < cv["learned"])]
    lows = [row["learned"] for row in learned]
    against = f"the pre-trained model's {pretrained:.2f} m" + (f" and constant velocity's {cv['learned']:.2f} m"
                                                               if cv is not None else "")
    if len(below) == len(learned):
        span = f"{min(lows):.2f} m" if f"{min(lows):.2f}" == f"{max(lows):.2f}" else f"{min(lows):.2f}-{max(lows):.2f} m"
        sentences.append(f"Learning {first} brought every learned method below {against} ({span} right after it).")
    else:
        missed = ", ".join(LABELS.get(row["method"], row["method"]) for row in learned if row not in below)
        sentences.append(f"Learning {first} did not bring every method below {against}: {missed} stayed above; "
                         "at this budget the comparison of forgetting says little.")
    vanilla, scl = rows.get("vanilla"), rows.get("scl")
    if vanilla is not None and scl is not None:
        later = " and ".join(order[1:])
        if scl["forgotten_ade"] < vanilla["forgotten_ade"]:
            share = (1 - scl["forgotten_ade"] / vanilla["forgotten_ade"]) * 100 if vanilla["forgotten_ade"] > 0 else 0
            sentences.append(
                f"While {later} were learned, Vanilla's error on {first} rose from {vanilla['learned']:.2f} to "
                f"{vanilla['end']:.2f} m (forgotten ADE {vanilla['forgotten_ade']:+.2f} m over the earlier tasks), "
                f"SCL's from {scl['learned']:.2f} to {scl['end']:.2f} m ({scl['forgotten_ade']:+.2f} m)"
                + (f": SCL forgot {share:.0f} % less." if share > 0 else "."))
        else:
            sentences.append(f"Here SCL did not forget less than Vanilla (forgotten ADE {scl['forgotten_ade']:+.2f} "
                             f"against {vanilla['forgotten_ade']:+.2f} m), unlike in the paper.")
    best = min(learned, key=lambda row: row["seq_end_ade"])
    sentences.append(f"After the last task, {LABELS.get(best['method'], best['method'])} has the lowest error over "
                     f"all tasks ({best['seq_end_ade']:.2f} m)"
                     + (f", constant velocity {cv['seq_end_ade']:.2f} m." if cv is not None else "."))
    seeds = sorted({row["seeds"] for row in story})
    sentences.append(f"({'/'.join(map(str, seeds))} seed{'s' if seeds != [1] else ''} per method; "
                     "differences of a few centimetres are within the noise of one run.)")
    return " ".join(sentences)
