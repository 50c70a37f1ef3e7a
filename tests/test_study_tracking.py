"""A study's record ends FAILED on any failure, its output writing included."""
from __future__ import annotations

import mlflow
import pytest

from scl_framework.core.errors import UserError
from scl_framework.experiments import reproduce as reproduction


@pytest.mark.slow
def test_a_study_whose_output_writing_fails_leaves_its_parent_run_failed(tmp_path, tracking_uri, tiny_job,
                                                                        monkeypatch):
    def broken(*args, **kwargs):
        raise UserError("disk full")

    monkeypatch.setattr(reproduction, "_write_outputs", broken)
    with pytest.raises(UserError, match="disk full"):
        reproduction.reproduce(tiny_job(tmp_path / "out", tracking_uri, methods=["cv"],
                                        orders=[("synthetic", "synthetic")]))
    client = mlflow.MlflowClient(tracking_uri)
    experiment = client.get_experiment_by_name("test-experiments")
    [parent] = [r for r in client.search_runs([experiment.experiment_id]) if "mlflow.parentRunId" not in r.data.tags]
    assert parent.info.status == "FAILED"
