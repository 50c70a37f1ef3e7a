"""Finished cells on disk, so a reproduction that stops resumes where it stopped.

The paper-budget grid takes hours; a kill, a reboot or the end of a working
day must not throw finished cells away. Every cell that finishes is written to
``OUT/cells/`` (a JSON file with the run result, then an ``.npz`` of its
per-example errors, the JSON last and atomically: a cell is either whole on
disk or absent). A later ``scl reproduce`` with the same ``--out`` and the same
configuration loads those cells instead of running them, so an interrupted
reproduction gives the same outputs as an uninterrupted one. ``state.json``
holds the configuration's fingerprint (another configuration is refused, not
mixed in), the MLflow parent run (the resumed reproduction keeps it) and the
wall time of every session, brought up to date at every finished cell (so a
session killed even by SIGKILL is recorded up to its last cell). Loading never
unpickles: JSON and ``numpy.load`` with ``allow_pickle=False``.
"""
from __future__ import annotations

import hashlib
import json
import re
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from scl_framework.core.atomic import write_atomic
from scl_framework.core.errors import UserError
from scl_framework.experiments.cell import CellResult
from scl_framework.experiments.grid import Cell


class CellStore:
    """``load(cell)`` / ``save(result)`` of finished cells under ``directory``, for one configuration."""

    def __init__(self, directory: str | Path, fingerprint: dict[str, Any], fresh: bool = False) -> None:
        self.directory = Path(directory)
        self._started: float | None = None
        self.fingerprint = json.loads(json.dumps(fingerprint, sort_keys=True, default=str))
        if fresh and self.directory.exists():
            shutil.rmtree(self.directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.state_path = self.directory / "state.json"
        if self.state_path.is_file():
            try:
                self.state = json.loads(self.state_path.read_text())
            except json.JSONDecodeError as exc:
                raise UserError(f"{self.state_path}: not valid JSON ({exc}); pass --fresh to start over") from None
            if self.state.get("fingerprint") != self.fingerprint:
                raise UserError(f"{self.directory} holds cells of another configuration "
                                f"({_difference(self.state.get('fingerprint') or {}, self.fingerprint)}); "
                                "pass another --out, or --fresh to discard them")
        else:
            self.state = {"fingerprint": self.fingerprint, "sessions": []}
            self.write_state()

    @property
    def examples_dir(self) -> Path:
        """Where the reproduction's aggregated examples are cached while it is unfinished."""
        return self.directory / "examples"

    def write_state(self) -> None:
        write_atomic(self.state_path, json.dumps(self.state, indent=1))

    def _paths(self, cell: Cell) -> tuple[Path, Path]:
        """The cell's .json and .npz (the suffix appended: a method's options may hold dots, ``lam=0.5``)."""
        readable = re.sub(r"[^\w.-]+", "_", cell.name)
        stem = f"{readable}-{hashlib.sha256(cell.name.encode()).hexdigest()[:8]}"
        return self.directory / f"{stem}.json", self.directory / f"{stem}.npz"

    def save(self, cell_result: CellResult) -> None:
        json_path, npz_path = self._paths(cell_result.cell)
        arrays = {f"{metric}_{i}_{j}": values
                  for metric, matrix in (("ade", cell_result.after_ade), ("fde", cell_result.after_fde))
                  for i, row in enumerate(matrix) for j, values in enumerate(row)}
        arrays |= {f"trajectory_{key}": values for key, values in cell_result.trajectories.items()}
        arrays |= {f"tracks_{j}": values for j, values in enumerate(cell_result.val_tracks)}
        arrays |= {f"before_ade_{j}": values for j, values in enumerate(cell_result.before_ade)}
        write_atomic(npz_path, lambda stream: np.savez(stream, **arrays))
        cell = cell_result.cell
        record = {"cell": {"order": list(cell.order), "method": cell.method, "seed": cell.seed,
                           "agents": cell.agents, **({} if cell.predictor is None else {"predictor": cell.predictor})},
                  "tasks": len(cell_result.after_ade), "wall_s": cell_result.wall_s,
                  **({"shared_tasks": cell_result.shared_tasks} if cell_result.shared_tasks else {}),
                  "result": cell_result.result}
        write_atomic(json_path, json.dumps(record))
        if self._started is not None:
            self._update_session(cells_run=1)

    def load(self, cell: Cell) -> CellResult | None:
        """The finished cell, or None when it has not finished (or its files are incomplete)."""
        json_path, npz_path = self._paths(cell)
        if not (json_path.is_file() and npz_path.is_file()):
            return None
        try:
            record = json.loads(json_path.read_text())
            with np.load(npz_path, allow_pickle=False) as arrays:
                tasks = record["tasks"]
                after = {metric: [[arrays[f"{metric}_{i}_{j}"] for j in range(tasks)] for i in range(tasks)]
                         for metric in ("ade", "fde")}
                trajectories = {name[len("trajectory_"):]: arrays[name] for name in arrays.files
                                if name.startswith("trajectory_")}
                tracks = [arrays[f"tracks_{j}"] for j in range(tasks)] if "tracks_0" in arrays.files else []
                before = [arrays[f"before_ade_{j}"] for j in range(tasks)] if "before_ade_0" in arrays.files else []
        except (OSError, KeyError, ValueError) as exc:
            raise UserError(f"{json_path}: unreadable finished cell ({exc}); delete it to run the cell again"
                            ) from None
        return CellResult(cell=cell, result=record["result"], after_ade=after["ade"], after_fde=after["fde"],
                          wall_s=float(record["wall_s"]), trajectories=trajectories, val_tracks=tracks,
                          before_ade=before, shared_tasks=list(record.get("shared_tasks", [])))

    @classmethod
    def open(cls, directory: str | Path) -> "CellStore":
        """The store of a finished or unfinished reproduction (``OUT/cells``), to read its cells."""
        state_path = Path(directory) / "state.json"
        if not state_path.is_file():
            raise UserError(f"{directory}: no reproduction's cells here (no state.json)")
        try:
            fingerprint = json.loads(state_path.read_text())["fingerprint"]
        except (json.JSONDecodeError, KeyError) as exc:
            raise UserError(f"{state_path}: not a reproduction's state ({exc})") from None
        return cls(directory, fingerprint)

    def finished(self) -> list[CellResult]:
        """Every finished cell in the store, in file-name order."""
        out = []
        for path in sorted(self.directory.glob("*.json")):
            if path.name == self.state_path.name:
                continue
            try:
                spec = json.loads(path.read_text())["cell"]
            except (json.JSONDecodeError, KeyError) as exc:
                raise UserError(f"{path}: unreadable finished cell ({exc}); delete it to run the cell again") from None
            cell = Cell(order=tuple(spec["order"]), method=spec["method"], seed=int(spec["seed"]),
                        agents=spec.get("agents"), predictor=spec.get("predictor"))
            result = self.load(cell)
            if result is not None:
                out.append(result)
        return out

    def begin_session(self, started: float, cells_loaded: int) -> None:
        """Record a session that began at ``started`` (``time.perf_counter()``); every ``save`` and
        ``end_session`` bring its wall time and cell count up to date."""
        self._started = started
        self.state["sessions"].append({"wall_s": 0.0, "cells_run": 0, "cells_loaded": cells_loaded})
        self.write_state()

    def end_session(self) -> None:
        self._update_session(cells_run=0)

    def _update_session(self, cells_run: int) -> None:
        session = self.state["sessions"][-1]
        session["wall_s"] = time.perf_counter() - self._started
        session["cells_run"] += cells_run
        self.write_state()

    @property
    def total_wall_s(self) -> float:
        return float(sum(s["wall_s"] for s in self.state["sessions"]))


def _difference(old: dict[str, Any], new: dict[str, Any]) -> str:
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    return "; ".join(f"{k}: {old.get(k)!r} there, {new.get(k)!r} now" for k in keys[:3]) or "unknown"
