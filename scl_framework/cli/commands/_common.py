"""Argument groups and output helpers shared by several sub-commands."""
from __future__ import annotations

import argparse
from typing import Any

from scl_framework.core.json_io import write_json  # noqa: F401  (the commands' one JSON writer)


def add_tracking_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tracking-uri", default="sqlite:///mlflow.db",
                        help="MLflow tracking URI (default: sqlite:///mlflow.db in the working directory)")
    parser.add_argument("--experiment", default="scl", help="MLflow experiment name (default: scl)")


def split_names(text: str | None) -> list[str] | None:
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


def format_matrix(labels: list[str], matrix: list[list[float]], title: str) -> str:
    """``matrix[i][j]`` (after task i, on task j) as an aligned text table."""
    width = max(10, *(len(l) + 2 for l in labels))
    head = f"{title:<{width}}" + "".join(f"{l:>{width}}" for l in labels)
    rows = [f"{'after ' + labels[i]:<{width}}" + "".join(f"{v:>{width}.3f}" for v in row)
            for i, row in enumerate(matrix)]
    return "\n".join([head, *rows])


def print_run_summary(result: dict[str, Any], tracking_uri: str, extra: str = "") -> None:
    """The error matrix, forgotten and seq-end errors, and where the MLflow run is."""
    print(format_matrix(result["tasks"], result["ade"], "ADE (m)"))
    print(f"forgotten ADE {result['forgotten_ade']:+.3f} m   seq-end ADE {result['seq_end_ade']:.3f} m   "
          f"seq-end FDE {result['seq_end_fde']:.3f} m")
    print(f"MLflow run {result['mlflow_run_id']} in {tracking_uri}{extra}")
