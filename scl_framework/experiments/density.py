"""Does crowd density change forgetting? Reproductions at several densities, side by side.

The paper's dense rows (SCL-10, SCL-20) come with a claim (its "Dense Scenarios" section): SCL
"scales well to dense scenarios with more agents achieving similar performance for 10 and 20
pedestrians", and "the forgotten ADE/FDE even decreases for some sequences". To check it, run the
same grid at each density (``scl reproduce --agents 10 --out dense10`` ...) and read them here: per
order and method, each density's forgotten and seq-end ADE with its 95 % interval, and its
difference to the first (reference) density with the interval of the difference. The densities are
separate simulations (no pedestrian in common), so the difference's interval comes from independent
bootstraps over tracks and seeds (:func:`~scl_framework.experiments.bootstrap.difference_ci`)::

    python -m scl_framework.experiments.density 6=dense-default 10=dense10 20=dense20 --out density.md
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scl_framework.core.atomic import write_atomic
from scl_framework.core.errors import UserError
from scl_framework.experiments.bootstrap import cluster_bootstrap_ci, difference_ci
from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.paper import ORDER_KEYS
from scl_framework.experiments.store import CellStore
from scl_framework.experiments.summary import forgotten_with_tracks, group, seq_end_with_tracks
from scl_framework.experiments.tables import LABELS

FIGURES = {"forgotten_ade": forgotten_with_tracks, "seq_end_ade": seq_end_with_tracks}


def density_rows(runs: Sequence[tuple[str, Sequence[CellResult]]]) -> list[dict[str, Any]]:
    """One row per (order, method, density) of ``runs`` ((label, cells) per density, the first the
    reference): each figure's pooled mean and 95 % interval, and, for the later densities, the
    difference to the reference row and its interval (keys ``<figure>``, ``<figure>_ci``,
    ``<figure>_diff``, ``<figure>_diff_ci``)."""
    groups = [(label, {(k[0], k[1]): members for k, members in group(cells).items()}) for label, cells in runs]
    paper_order = [tuple(order.split(",")) for order in ORDER_KEYS]
    keys = sorted({key for _, by_key in groups for key in by_key},
                  key=lambda k: (paper_order.index(k[0]) if k[0] in paper_order else len(paper_order), k))
    rows = []
    for order, method in keys:
        reference = None
        for label, by_key in groups:
            members = by_key.get((order, method))
            if not members:
                continue
            row: dict[str, Any] = {"order": ",".join(order), "method": method, "density": label,
                                   "seeds": len(members)}
            samples = {}
            for name, pick in FIGURES.items():
                samples[name] = [pick(c, "ade") for c in members]
                row[name] = float(np.concatenate([v for v, _ in samples[name]]).mean())
                row[f"{name}_ci"] = list(cluster_bootstrap_ci(samples[name]))
                if reference is not None:
                    row[f"{name}_diff"] = row[name] - reference[0][name]
                    row[f"{name}_diff_ci"] = list(difference_ci(samples[name], reference[1][name]))
            if reference is None:
                reference = (row, samples)
            rows.append(row)
    return rows


def _figure(row: dict[str, Any], key: str, sign: bool) -> str:
    fmt = "{:+.3f}" if sign else "{:.3f}"
    low, high = row[f"{key}_ci"]
    return f"{fmt.format(row[key])} [{fmt.format(low)}, {fmt.format(high)}]"


def density_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a table: figures with their intervals, differences to the reference density."""
    head = ["order", "method", "pedestrians", "seeds", "forgotten ADE", "vs reference", "seq-end ADE", "vs reference"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [row["order"].replace(",", " → "), LABELS.get(row["method"], row["method"]), row["density"],
                 str(row["seeds"])]
        for key in FIGURES:
            cells.append(_figure(row, key, key.startswith("forgotten")))
            cells.append(_figure(row, f"{key}_diff", True) if f"{key}_diff" in row else "")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scl_framework.experiments.density", description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", help="LABEL=OUT: a reproduction's --out folder and its density label; "
                                                "the first is the reference")
    parser.add_argument("--out", help="write the table here (default: print it)")
    args = parser.parse_args(argv)
    try:
        runs = []
        for spec in args.runs:
            label, sep, folder = spec.partition("=")
            if not sep or not label or not folder:
                raise UserError(f"'{spec}': expected LABEL=OUT, e.g. 10=dense10")
            runs.append((label, CellStore.open(Path(folder) / "cells").finished()))
        text = density_markdown(density_rows(runs))
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.out:
        write_atomic(Path(args.out), text)
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
