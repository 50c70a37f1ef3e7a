"""An interrupted reproduction resumes from its finished cells and gives the uninterrupted result."""
from __future__ import annotations

import json

import mlflow
import pytest

from scl_framework.core.errors import UserError
from scl_framework.experiments import backends
from scl_framework.experiments.reproduce import reproduce


pytestmark = pytest.mark.slow  # every test here takes >= ~3 s (the first on the module MLflow store pays ~2.5 s for it): deselected by default

ORDERS = [("synthetic", "synthetic")]


def rows(data: dict) -> list:
    """The table's rows without their wall times."""
    return sorted(({k: v for k, v in r.items() if k != "wall_s"} for r in data["rows"]),
                  key=lambda r: (r["order"], r["method"]))


@pytest.fixture(scope="module")
def tracking(tmp_path_factory):
    return f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"


@pytest.fixture(scope="module")
def uninterrupted(tiny_job, tmp_path_factory, tracking):
    return reproduce(tiny_job(tmp_path_factory.mktemp("whole"), tracking, orders=ORDERS, seeds=2))


class Interrupt(Exception):
    pass


def counting_run_cell(monkeypatch, fail_at: int | None = None, before_failing=lambda: None) -> list:
    """Replace the backends' run_cell by one that records its cells (and raises at call ``fail_at``)."""
    calls, real = [], backends.run_cell

    def run_cell(cell, *args, **kwargs):
        calls.append(cell)
        if fail_at is not None and len(calls) == fail_at:
            before_failing()
            raise Interrupt
        return real(cell, *args, **kwargs)

    monkeypatch.setattr(backends, "run_cell", run_cell)
    return calls


def test_interrupted_reproduction_resumes_to_the_same_result(tiny_job, tmp_path, tracking, uninterrupted, monkeypatch):
    seen_at_failure = []
    calls = counting_run_cell(monkeypatch, fail_at=3, before_failing=lambda: seen_at_failure.append(
        json.loads((tmp_path / "cells" / "state.json").read_text())["sessions"]))
    with pytest.raises(Interrupt):
        reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, seeds=2))
    # recorded before the failure, as a SIGKILL would have left it, not only by the cleanup after it
    [[session]] = seen_at_failure
    assert session["cells_run"] == 2 and session["wall_s"] > 0
    state = json.loads((tmp_path / "cells" / "state.json").read_text())
    parent = state["study_info"]["mlflow_parent_run_id"]
    assert mlflow.MlflowClient(tracking).get_run(parent).info.status == "FAILED"
    assert len(list((tmp_path / "cells").glob("*.npz"))) == 2  # the two cells before the interruption

    calls = counting_run_cell(monkeypatch)
    data = reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, seeds=2))
    assert len(calls) == 2  # only the unfinished cells ran
    assert rows(data) == rows(uninterrupted)
    assert data["significance"] == uninterrupted["significance"]
    assert data["mlflow_parent_run_id"] == parent  # one parent run for the whole reproduction
    assert mlflow.MlflowClient(tracking).get_run(parent).info.status == "FINISHED"
    assert data["sessions"] == 2 and data["wall_s_all_sessions"] >= data["wall_s"]
    assert not (tmp_path / "cells" / "examples").exists()  # the example cache goes once complete


def test_more_seeds_reuse_the_finished_ones(tiny_job, tmp_path, tracking, uninterrupted, monkeypatch):
    reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, seeds=1))
    calls = counting_run_cell(monkeypatch)
    data = reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, seeds=2))
    assert {c.seed for c in calls} == {1}
    assert rows(data) == rows(uninterrupted)


def test_another_configuration_is_refused_and_fresh_starts_over(tiny_run, tiny_job, tmp_path, tracking, monkeypatch):
    reproduce(tiny_job(tmp_path, tracking, orders=ORDERS))
    longer = {**tiny_run, "train": {"steps": 5, "eval_every": 2}}
    with pytest.raises(UserError, match=r"another configuration.*run_options"):
        reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, run_options=longer))
    calls = counting_run_cell(monkeypatch)
    reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, run_options=longer, fresh=True))
    assert len(calls) == 2


def test_incomplete_cell_runs_again_and_corrupt_cell_is_named(tiny_job, tmp_path, tracking, monkeypatch):
    reproduce(tiny_job(tmp_path, tracking, orders=ORDERS))
    vanilla_npz = next((tmp_path / "cells").glob("*vanilla*.npz"))
    vanilla_npz.with_suffix(".json").unlink()  # as if killed between writing the two files
    calls = counting_run_cell(monkeypatch)
    reproduce(tiny_job(tmp_path, tracking, orders=ORDERS))
    assert [c.method for c in calls] == ["vanilla"]

    vanilla_npz.write_bytes(b"not an npz")
    with pytest.raises(UserError, match=vanilla_npz.with_suffix(".json").name):
        reproduce(tiny_job(tmp_path, tracking, orders=ORDERS))


def test_report_only_writes_the_finished_cells_outputs_and_runs_nothing(tiny_job, tmp_path, tracking, monkeypatch):
    with pytest.raises(UserError, match="no reproduction here"):
        reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, report_only=True))
    one_seed = reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, seeds=1))
    client = mlflow.MlflowClient(tracking)
    experiment = [client.get_experiment_by_name("test-experiments").experiment_id]
    runs_before = len(client.search_runs(experiment))
    (tmp_path / "table.md").unlink()

    calls = counting_run_cell(monkeypatch)
    report = reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, seeds=2, report_only=True))
    assert calls == []  # the missing seed is not run
    assert rows(report) == rows(one_seed) and all(r["seeds"] == 1 for r in report["rows"])
    assert (report["cells_finished"], report["cells_total"]) == (2, 4)
    # the run's own time survives the report (its wall_s is the report's)
    assert report["sessions"] == one_seed["sessions"] == 1
    assert report["wall_s_all_sessions"] == pytest.approx(one_seed["wall_s_all_sessions"])
    assert (tmp_path / "table.md").read_text().startswith("*Partial: 2 of 4 cells finished; each row pools 1 of 2")
    assert len(client.search_runs(experiment)) == runs_before  # logs nothing
    complete = reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, seeds=1, report_only=True))
    assert rows(complete) == rows(one_seed) and not (tmp_path / "table.md").read_text().startswith("*Partial")
    with pytest.raises(UserError, match="cannot be combined with --fresh"):
        reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, report_only=True, fresh=True))
