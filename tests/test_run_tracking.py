"""End to end: `scl run` logs its params, metrics and result JSON to the sqlite store."""
from __future__ import annotations

import json

import mlflow
import pytest

from scl_framework.cli.main import main
from scl_framework.learning.hookspecs import hookimpl as scl_hookimpl

pytestmark = pytest.mark.slow  # each test pays for an MLflow sqlite store (~3-5 s)


@pytest.fixture(scope="module")
def tracked_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("run")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    config = tmp / "tiny.toml"
    config.write_text("task_length = 16.0\nval_size = 8\nstride = 5\n[train]\nsteps = 4\nbatch_size = 8\neval_every = 2\n")
    out = tmp / "result.json"
    argv = ["run", "--predictor", "lstm", "--strategy", "vanilla", "--tasks", "synthetic,synthetic",
            "--seed", "3", "--config", str(config), "--json", str(out), "--tracking-uri", uri, "--experiment", "t"]
    assert main(argv) == 0
    return uri, json.loads(out.read_text())


def test_result_json_has_the_contract_keys(tracked_run):
    _, result = tracked_run
    for key in ("predictor", "strategy", "tasks", "seed", "ade", "fde", "ade_std", "fde_std", "before_ade",
                "before_fde", "forgotten_ade", "forgotten_fde", "forgotten_ade_std", "forgotten_fde_std",
                "seq_end_ade", "seq_end_fde", "seq_end_ade_std", "seq_end_fde_std", "n_train", "n_val",
                "timing", "mlflow_run_id"):
        assert key in result, key
    assert result["tasks"] == ["synthetic", "synthetic-2"] and result["seed"] == 3
    assert len(result["ade"]) == 2 and all(len(row) == 2 for row in result["ade"])
    assert result["n_val"] == [8, 8] and min(result["n_train"]) > 0
    assert len(result["timing"]["adapt_s"]) == 2 and result["timing"]["task_s"] == 16.0
    last = result["ade"][-1]
    assert result["seq_end_ade"] == pytest.approx(sum(last) / 2, rel=1e-6)
    assert result["forgotten_ade"] == pytest.approx(result["ade"][1][0] - result["ade"][0][0], abs=1e-6)


def test_the_run_is_in_the_sqlite_store(tracked_run, tmp_path):
    uri, result = tracked_run
    mlflow.set_tracking_uri(uri)
    runs = mlflow.search_runs(experiment_names=["t"], output_format="list")
    assert [r.info.run_id for r in runs] == [result["mlflow_run_id"]]
    run = runs[0]
    assert run.data.params["strategy"] == "vanilla" and run.data.params["train.steps"] == "4"
    assert run.data.params["train.lr"] == "0.001" and run.data.tags["seed"] == "3"
    assert "git_commit" in run.data.tags
    assert run.data.tags["method"] == "vanilla" and run.info.run_name.startswith("vanilla s3 ")
    assert not any("tracking" in key or "experiment" in key for key in run.data.params)  # where, not what
    assert run.data.metrics["seq_end_ade"] == pytest.approx(result["seq_end_ade"])
    client = mlflow.MlflowClient(uri)
    steps = [m.step for m in client.get_metric_history(run.info.run_id, "loss/task")]
    assert steps == list(range(1, 9))  # 4 steps per task, 2 tasks, batched writes lose nothing
    ade_history = client.get_metric_history(run.info.run_id, "ade/synthetic")
    assert len(ade_history) >= 3
    path = client.download_artifacts(run.info.run_id, "result.json", str(tmp_path))
    logged = json.loads(open(path).read())
    assert logged["seq_end_ade"] == pytest.approx(result["seq_end_ade"])
    assert run.info.status == "FINISHED"


class Boom:
    """A plugin that makes the second task's adaptation raise."""

    @scl_hookimpl
    def scl_before_task(self, task) -> None:
        if task.index == 1:
            raise RuntimeError("boom in task 2")


def test_a_run_that_raises_is_marked_failed_with_its_error(tmp_path):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.sequence import run_sequence

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    config = RunConfig(predictor="lstm", tasks=["synthetic", "synthetic"], task_length=16.0, val_size=8, stride=5,
                       train={"steps": 2, "eval_every": 0}, plugins=["mlflow"])
    with pytest.raises(RuntimeError, match="boom"):
        run_sequence(config, extra_plugins=[Boom()], plugin_options={"tracking_uri": uri, "experiment": "f"})
    (run,) = mlflow.MlflowClient(uri).search_runs([mlflow.MlflowClient(uri).get_experiment_by_name("f").experiment_id])
    assert run.info.status == "FAILED"
    assert run.data.tags["error"] == "RuntimeError: boom in task 2"
    assert [m.step for m in mlflow.MlflowClient(uri).get_metric_history(run.info.run_id, "loss/task")] == [1, 2]


def test_a_cv_run_is_tagged_as_cv_not_as_a_strategy(tmp_path):
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.sequence import run_sequence

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    config = RunConfig(predictor="cv", tasks=["synthetic"], task_length=16.0, val_size=8, stride=5,
                       train={"steps": 2, "eval_every": 0}, plugins=["mlflow"])
    result = run_sequence(config, plugin_options={"tracking_uri": uri}).result
    run = mlflow.MlflowClient(uri).get_run(result["mlflow_run_id"])
    assert (run.data.tags["method"], run.data.tags["strategy"]) == ("cv", "none")
    assert run.info.run_name == "cv s0 synthetic"
    assert (tmp_path / "mlruns").is_dir()  # artifacts beside the store, not in the working directory


def test_a_plugin_that_refuses_the_run_at_its_start_leaves_no_record_running(tmp_path, tracking_uri):
    import mlflow

    from scl_framework.core.config import RunConfig
    from scl_framework.core.errors import UserError
    from scl_framework.drivers.sequence import run_sequence
    from scl_framework.learning.hookspecs import hookimpl

    class Refuses:
        @hookimpl(trylast=True)  # after the tracker opened its record
        def scl_run_start(self) -> None:
            raise UserError("not this run")

    config = RunConfig(predictor="cv", strategy="vanilla", tasks=["synthetic"], task_length=16.0, val_size=8,
                       plugins=["mlflow"])
    with pytest.raises(UserError, match="not this run"):
        run_sequence(config, extra_plugins=[Refuses()], plugin_options={"tracking_uri": tracking_uri})
    client = mlflow.MlflowClient(tracking_uri)
    [run] = client.search_runs([client.get_experiment_by_name("scl").experiment_id])
    assert run.info.status == "FAILED"
