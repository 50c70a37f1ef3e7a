"""`scl run --strategy S` for every built-in and a combination, and a third-party strategy package."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from scl_framework.cli.main import main

pytestmark = pytest.mark.slow  # every test here takes >= ~3 s: deselected by default

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "my_strategy"
@pytest.fixture(scope="module")
def vanilla(tmp_path_factory, run_strategy) -> dict:
    return run_strategy(tmp_path_factory.mktemp("vanilla"), "vanilla")


@pytest.mark.parametrize("strategy", ["ewc", "coreset", "si", "scl", "offline", "mas", "si+coreset"])
def test_scl_run_with_each_built_in_strategy(strategy, tmp_path, vanilla, run_strategy):
    result = run_strategy(tmp_path, strategy)
    assert result["strategy"] == strategy and result["tasks"] == ["synthetic", "synthetic-2"]
    assert isinstance(result["forgotten_ade"], float)
    # same data, same seed: the first task is learned as by vanilla (nothing to remember yet),
    # and the strategy changes what is learned on the second
    assert result["ade"][0] == pytest.approx(vanilla["ade"][0])
    assert result["ade"][1] != pytest.approx(vanilla["ade"][1], abs=1e-6)


def test_a_third_party_strategy_package_installs_and_runs_by_name(tmp_path, tiny_toml):
    source, site = tmp_path / "my_strategy", tmp_path / "site"
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(source)], check=True, capture_output=True)
    config, out = tmp_path / "tiny.toml", tmp_path / "l2.json"
    config.write_text(tiny_toml)
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = subprocess.run([sys.executable, "-m", "scl_framework.cli.main", "run", "--predictor", "lstm",
                           "--strategy", "l2+coreset", "--tasks", "synthetic,synthetic", "--config", str(config),
                           "--json", str(out), "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"],
                          env=env, cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(out.read_text())["strategy"] == "l2+coreset"
    listed = subprocess.run([sys.executable, "-m", "scl_framework.cli.main", "list", "--json"], env=env,
                            capture_output=True, text=True, check=True)
    assert "l2" in json.loads(listed.stdout)["strategies"]
