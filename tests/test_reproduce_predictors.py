"""`scl reproduce --predictors a,b`: the predictor as an axis of the grid, in one table, resumable,
with nested MLflow runs that `scl compare --group-by predictor` summarises."""
from __future__ import annotations

import dataclasses
import json

import pytest

from scl_framework.cli.commands.reproduce import job_from_args
from scl_framework.cli.main import build_parser, main
from scl_framework.experiments.compare import group_runs, list_runs
from scl_framework.experiments.reproduce import reproduce


ARGS = ["reproduce", "--quick", "--predictors", "lstm_grid,attention", "--methods", "cv,vanilla,scl",
        "--orders", "synthetic,synthetic", "--seeds", "1"]


def job(out, tracking, run_options):
    args = build_parser().parse_args([*ARGS, "--out", str(out), "--tracking-uri", tracking])
    return dataclasses.replace(job_from_args(args), run_options=run_options, workers=1, progress=False)


@pytest.mark.slow
def test_one_table_with_both_predictors_resumes_and_groups_in_compare(tmp_path, tracking_uri, capsys, tiny_run):
    out = tmp_path / "repro"
    data = reproduce(job(out, tracking_uri, tiny_run))
    assert sorted((r["method"], r["predictor"]) for r in data["rows"]) == [
        ("cv", "cv"), ("scl", "attention"), ("scl", "lstm_grid"), ("vanilla", "attention"), ("vanilla", "lstm_grid")]
    table = (out / "table.md").read_text()
    assert table.startswith("| Method | Predictor |") and "| lstm_grid |" in table and "| attention |" in table
    assert {t.get("predictor") for t in data["significance"]} == {"attention", "lstm_grid"}
    assert "| Predictor |" in (out / "significance.md").read_text()
    assert all(len(r["seq_end_ade_ci"]) == 2 for r in data["rows"])
    again = reproduce(job(out, tracking_uri, tiny_run))  # every cell finished: resumed, none run again
    assert json.loads(json.dumps(again["rows"])) == json.loads(json.dumps(data["rows"]))
    assert "resuming: 5 of 5 cells" in capsys.readouterr().err
    runs = list_runs(tracking_uri)
    assert sorted(r["predictor"] for r in runs) == ["attention", "attention", "cv", "lstm_grid", "lstm_grid"]
    assert len({r["parent_run_id"] for r in runs}) == 1 and runs[0]["parent_run_id"]
    groups = {g["predictor"]: g for g in group_runs(runs, "predictor")}
    assert groups["attention"]["runs"] == 2 and groups["cv"]["runs"] == 1
    assert main(["compare", "--tracking-uri", tracking_uri, "--group-by", "predictor"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].split()[:2] == ["predictor", "runs"] and len(printed) == 4


def test_predictors_named_twice_is_a_one_line_error(tmp_path, tiny_run):
    from scl_framework.core.errors import UserError

    with pytest.raises(UserError, match="named twice"):
        reproduce(dataclasses.replace(job(tmp_path, "sqlite:///x.db", tiny_run), predictors=["attention", "attention"]))
