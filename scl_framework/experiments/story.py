"""The paper's story on one task order, as a table and as a paragraph generated from the numbers.

The story of the paper's Figure on square: the first environment's error drops
while it is learned (below the pre-trained model's and below constant
velocity's), then rises again while the later environments are learned —
much for Vanilla, little for SCL. :func:`first_task_story` extracts, for every
method of one order, the first task's error before learning (the pre-trained
model), right after learning it and after the last task, beside the
method's forgotten and sequence-end errors, each with its 95 % interval
(bootstrap over tracks and seeds, as the tables'); :func:`story_markdown` prints
them and :func:`reading` says in words what they show, and where they do not
show it.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from scl_framework.experiments import summary
from scl_framework.experiments.bootstrap import cluster_bootstrap_ci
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
        row = {
            "method": method, "seeds": len(results),
            "pretrained": float(np.mean([r["before_ade"][0] for r in results])),
            "learned": float(np.mean([r["ade"][0][0] for r in results])),
            "end": float(np.mean([r["ade"][-1][0] for r in results])),
            "forgotten_ade": float(np.mean([r["forgotten_ade"] for r in results])),
            "seq_end_ade": float(np.mean([r["seq_end_ade"] for r in results])),
        }
        story.append(row | intervals(by_method[method]))
    return story


def intervals(cells: Sequence[CellResult]) -> dict[str, list[float]]:
    """``KEY_ci`` of the story's figures (95 %, bootstrap over the tracks and seeds, as the tables'),
    for those whose per-example errors the cells hold (none for stored cells without them)."""
    if not all(c.after_ade for c in cells):
        return {}
    first = [summary.task_tracks(c, 0) for c in cells]
    picks = {"learned": lambda c: c.after_ade[0][0], "end": lambda c: c.after_ade[-1][0]}
    if all(c.before_ade for c in cells):
        picks["pretrained"] = lambda c: c.before_ade[0]
    out = {f"{key}_ci": list(cluster_bootstrap_ci([(pick(c), t) for c, t in zip(cells, first)]))
           for key, pick in picks.items()}
    out["forgotten_ade_ci"] = list(cluster_bootstrap_ci([summary.forgotten_with_tracks(c, "ade") for c in cells]))
    out["seq_end_ade_ci"] = list(cluster_bootstrap_ci([summary.seq_end_with_tracks(c, "ade") for c in cells]))
    return out


def _figure(row: dict[str, Any], key: str, sign: bool = False) -> str:
    fmt = "{:+.3f}" if sign else "{:.3f}"
    interval = row.get(f"{key}_ci")
    text = fmt.format(row[key])
    return text if interval is None else f"{text} [{fmt.format(interval[0])}, {fmt.format(interval[1])}]"


def story_markdown(story: Sequence[dict[str, Any]], order: Sequence[str]) -> str:
    """The story as a Markdown table (ADE in metres)."""
    first = order[0]
    intervals_shown = any(key.endswith("_ci") for row in story for key in row)
    lines = [f"ADE (m) on {first} along {' → '.join(order)}, mean over seeds"
             + (" [95 % interval, bootstrap over tracks and seeds]" if intervals_shown else "") + ":", "",
             f"| method | {first}: pre-trained | {first}: after learning it | {first}: after {order[-1]} "
             "| forgotten ADE | seq-end ADE |", "|---|---|---|---|---|---|"]
    for row in story:
        lines.append(f"| {LABELS.get(row['method'], row['method'])} | {_figure(row, 'pretrained')} | "
                     f"{_figure(row, 'learned')} | {_figure(row, 'end')} | {_figure(row, 'forgotten_ade', True)} | "
                     f"{_figure(row, 'seq_end_ade')} |")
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
