"""The learnability table and the interference matrix, read from a reproduction's cells."""
from __future__ import annotations

import json

import numpy as np
import pytest

from scl_framework.experiments import learnability
from scl_framework.experiments.reproduce import reproduce
from scl_framework.experiments.store import CellStore


def test_learnability_reads_each_first_task_once_per_seed(tmp_path, tiny_job, tracking_uri):
    orders = [("synthetic", "square-open"), ("square-open", "synthetic"), ("synthetic", "square-open", "synthetic")]
    reproduce(tiny_job(tmp_path, tracking_uri, orders=orders, seeds=2))
    cells = CellStore.open(tmp_path / "cells").finished()
    result = learnability.learnability(cells)
    assert result["environments"] == ["square-open", "synthetic"]
    assert set(result["after"]) == {"square-open", "synthetic"}
    # the learned-alone error is the first task's matrix entry of the Vanilla cells, pooled over the seeds
    firsts = {c.cell.seed: c for c in cells if c.cell.method == "vanilla" and c.cell.order[0] == "square-open"}
    expected = np.concatenate([c.after_ade[0][0] for c in firsts.values()]).astype(np.float64).mean()
    figure = result["after"]["square-open"]["square-open"]
    assert figure["ade"] == pytest.approx(expected, rel=1e-12) and figure["seeds"] == 2
    assert figure["low"] <= figure["ade"] <= figure["high"]
    # constant velocity does not learn: its error is the one it had on each validation set
    cv = [c for c in cells if c.cell.method == "cv" and c.cell.order[0] == "synthetic"]
    assert result["cv"]["synthetic"]["ade"] == pytest.approx(np.concatenate([c.after_ade[0][0] for c in cv]).astype(np.float64).mean())
    assert result["before"]["synthetic"]["ade"] != result["after"]["synthetic"]["synthetic"]["ade"]
    assert learnability.main([str(tmp_path), "--json", str(tmp_path / "l.json")]) == 0
    assert json.loads((tmp_path / "l.json").read_text())["environments"] == ["square-open", "synthetic"]


def test_learnability_without_vanilla_cells_is_a_clear_error(tmp_path, tiny_job, tracking_uri, capsys):
    reproduce(tiny_job(tmp_path, tracking_uri, methods=["cv"], orders=[("synthetic", "square-open")]))
    assert learnability.main([str(tmp_path)]) == 2
    assert "no finished Vanilla cell" in capsys.readouterr().err
