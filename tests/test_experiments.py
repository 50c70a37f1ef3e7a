"""A tiny reproduction (synthetic environment, small LSTM, tiny budget): outputs, JSON, MLflow, cache."""
from __future__ import annotations

import json

import pytest
import torch

from scl_framework.pipeline.example_cache import ExampleCache
from scl_framework.experiments.compare import list_runs
from scl_framework.experiments.reproduce import OUTPUTS, reproduce


@pytest.fixture(scope="module")
def tracking(tmp_path_factory):
    return f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"


@pytest.fixture(scope="module")
def tiny(tiny_job, tmp_path_factory, tracking):
    out = tmp_path_factory.mktemp("repro")
    return out, reproduce(tiny_job(out, tracking))


@pytest.mark.slow
def test_tiny_reproduction_writes_every_output(tiny):
    out, data = tiny
    for name in OUTPUTS:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert json.loads((out / "reproduction.json").read_text())["rows"] == json.loads(json.dumps(data["rows"]))
    assert data["environments"]["synthetic"]["class"] == "scl_framework.environments.synthetic:SyntheticCrossing"


@pytest.mark.slow
def test_rows_follow_the_contract(experiment_orders, tiny):
    _, data = tiny
    keys = {"order", "method", "agents", "forgotten_ade", "forgotten_ade_std", "forgotten_fde",
            "forgotten_fde_std", "seq_end_ade", "seq_end_ade_std", "seq_end_fde", "seq_end_fde_std", "seeds"}
    assert {(r["order"], r["method"]) for r in data["rows"]} == {
        (",".join(o), m) for o in experiment_orders for m in ("cv", "vanilla")}
    for row in data["rows"]:
        assert keys <= set(row)
        assert row["agents"] == 6 and row["seeds"] == 1
        assert row["seq_end_ade"] > 0 and row["seq_end_ade_std"] >= 0
    cv = [r for r in data["rows"] if r["method"] == "cv"]
    assert all(r["forgotten_ade"] == 0 and r["forgotten_fde"] == 0 for r in cv)  # CV does not learn
    assert data["significance"] == []  # no scl in this grid


@pytest.mark.slow
def test_mlflow_parent_and_nested_cell_runs(tiny, tracking):
    import mlflow

    _, data = tiny
    client = mlflow.MlflowClient(tracking)
    parent = client.get_run(data["mlflow_parent_run_id"])
    assert parent.info.status == "FINISHED"
    artifacts = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"table.md", "table.tex", "significance.md", "square_curve.png"} <= artifacts
    children = client.search_runs([parent.info.experiment_id],
                                  f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
    assert len(children) == len(data["cells"]) == 4
    vanilla = next(r for r in children if r.data.tags["method"] == "vanilla")
    history = client.get_metric_history(vanilla.info.run_id, "ade/synthetic")
    assert len(history) > 2  # the learning curve as step metrics


@pytest.mark.slow
def test_compare_lists_the_cell_runs(tiny, tracking):
    runs = list_runs(tracking, "test-experiments", strategy="vanilla", predictor="lstm")
    assert len(runs) == 2 and all(r["strategy"] == "vanilla" for r in runs)
    assert all(isinstance(r["seq_end_ade"], float) for r in runs)
    assert len(list_runs(tracking, "test-experiments", predictor="cv")) == 2
    assert list_runs(tracking, "test-experiments", strategy="no-such-strategy") == []


def test_cache_gives_the_same_examples(tmp_path):
    calls = []

    def build():
        calls.append(1)
        td = torch.arange(6.0).reshape(3, 2)
        from tensordict import TensorDict

        return TensorDict({("obs", "vel"): td, ("meta", "task"): torch.zeros(3, dtype=torch.int64)}, [3]), {"n": 3}

    for cache in (ExampleCache(), ExampleCache(tmp_path)):
        calls.clear()
        first, _ = cache.get("k", 0, build)
        second, stats = cache.get("k", 2, build)
        assert len(calls) == 1 and stats == {"n": 3}
        assert torch.equal(first["obs", "vel"], second["obs", "vel"])
        assert first["meta", "task"].tolist() == [0, 0, 0] and second["meta", "task"].tolist() == [2, 2, 2]
