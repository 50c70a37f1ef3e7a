"""Methods with options (``lwf[lam=10]``): parsed, run, named as written in tables and records; MLflow
holds every option of the strategies that ran, defaults included, and none of those that did not."""
from __future__ import annotations

import pytest

from scl_framework.core.errors import UserError
from scl_framework.core.method_spec import parse_method, split_top
from scl_framework.experiments.compare import group_runs, list_runs
from scl_framework.experiments.reproduce import reproduce


def test_methods_split_outside_brackets_and_parse_their_options():
    assert split_top("vanilla, scl,lwf[lam=10,x=true],derpp[alpha=0.3]") == [
        "vanilla", "scl", "lwf[lam=10,x=true]", "derpp[alpha=0.3]"]
    spec = parse_method("scl[ewc.lam=500,coreset.size=50]")
    assert spec.strategy == "scl" and spec.options == {"ewc": {"lam": 500}, "coreset": {"size": 50}}
    assert parse_method("ewc[mode=online]").options == {"": {"mode": "online"}}
    for bad in ("lwf[lam]", "lwf[lam=1", "[lam=1]"):
        with pytest.raises(UserError):
            parse_method(bad)


@pytest.fixture(scope="module")
def variants(tiny_job, tmp_path_factory):
    out = tmp_path_factory.mktemp("variants")
    tracking = f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"
    job = tiny_job(out, tracking, methods=["vanilla", "lwf[lam=10]", "lwf"], orders=[("synthetic", "synthetic")],
                   reference="lwf")
    with pytest.MonkeyPatch.context() as patch:  # a module's fixture runs before the per-test chdir
        patch.chdir(out)
        return out, reproduce(job), tracking


@pytest.mark.slow
def test_variants_are_rows_named_as_written_and_recorded_with_their_effective_options(variants):
    import mlflow

    out, data, tracking = variants
    assert [r["method"] for r in data["rows"]] == ["vanilla", "lwf[lam=10]", "lwf"]
    assert "lwf[lam=10]" in (out / "table.md").read_text()
    assert {t["baseline"] for t in data["significance"]} == {"vanilla", "lwf[lam=10]"}  # --reference lwf
    client = mlflow.MlflowClient(tracking)
    runs = {r.data.tags["method"]: r for r in client.search_runs(
        [client.get_experiment_by_name("test-experiments").experiment_id], "tags.mlflow.parentRunId != ''")
        if "method" in r.data.tags}
    assert runs["lwf[lam=10]"].data.params["strategy_options.lwf.lam"] == "10"
    assert runs["lwf"].data.params["strategy_options.lwf.lam"] == "1.0"  # the default, recorded
    for method, run in runs.items():  # the profile's EWC options only where EWC runs: nowhere here
        assert not any(key.startswith("strategy_options.ewc") for key in run.data.params), method
    assert not any(key.startswith("strategy_options.") for key in runs["vanilla"].data.params)
    study = [r for r in client.search_runs([client.get_experiment_by_name("test-experiments").experiment_id])
             if "mlflow.parentRunId" not in r.data.tags]
    assert len(study) == 1 and "seq_end_ade/lwf.lam-10/synthetic-synthetic" in study[0].data.metrics
    assert not list(out.glob("mlflow-spool-*"))  # every write was sent: MLflow took the variant's keys
    groups = {g["strategy"]: g["runs"] for g in group_runs(list_runs(tracking, "test-experiments"), "strategy")}
    assert groups["lwf[lam=10]"] == 1 and groups["lwf"] == 1  # scl compare tells the variants apart


def test_a_reference_that_does_not_run_is_an_error(tiny_job, tmp_path):
    with pytest.raises(UserError, match="--reference lwf"):
        tiny_job(tmp_path, "sqlite:///x.db", methods=["vanilla"], reference="lwf").validate()
