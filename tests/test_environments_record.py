"""Which environments a run used: ``environments`` in the run result, the reproduction's fingerprint and JSON."""
from __future__ import annotations

import json

from scl_framework.cli.main import main
from scl_framework.experiments.reproduce import Reproduction, environments_used, fingerprint
from scl_framework.sources.recorded import recorded_tasks


def test_run_result_names_each_task_environment_class_and_options(tmp_path, tiny_config, tracking_uri):
    out = tmp_path / "result.json"
    assert main(["run", "--predictor", "cv", "--strategy", "vanilla", "--tasks", "square-ring,hall",
                 "--config", str(tiny_config), "--json", str(out), "--tracking-uri", tracking_uri]) == 0
    environments = json.loads(out.read_text())["environments"]
    assert environments["square-ring"] == {"env": "square-ring", "class": "scl_framework.environments.square_ring:SquareRing",
                                           "agents": 6, "options": {}}
    assert environments["hall"]["class"] == "scl_framework.environments.hall:Hall" and environments["hall"]["agents"] == 5


def test_recorded_tasks_name_their_files(tmp_path):
    path = tmp_path / "walk.csv"
    path.write_text("time,id,x,y,vx,vy\n" + "".join(f"{k * 0.2:.1f},1,{k * 0.2:.2f},0,1,0\n" for k in range(50)))
    tasks, _ = recorded_tasks([path])
    assert tasks[0].environment == {"tracks": [str(path.resolve())], "map": None}


def test_reproduction_fingerprint_tells_a_renamed_environment_apart(tmp_path):
    paper = Reproduction(tmp_path, orders=[("square", "hall")], agents=10)
    old = Reproduction(tmp_path, orders=[("square-ring", "hall")], agents=10)
    used = environments_used(paper)
    assert list(used) == ["square", "hall"]
    assert used["square"] == {"env": "square", "class": "scl_framework.environments.square:Square", "agents": 10,
                              "options": {"agents": 10}}
    assert fingerprint(paper, {})["environments"] != fingerprint(old, {})["environments"]
