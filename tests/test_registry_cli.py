"""Entry-point registries, a third-party plugin distribution, and CLI errors."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from scl_framework.core import registry
from scl_framework.cli.main import main
from scl_framework.learning.factories import build_strategies, strategy_parts

SCL = [sys.executable, "-m", "scl_framework.cli.main"]


def test_list_json_shows_the_built_ins(capsys):
    assert main(["list", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert set(found) == {"strategies", "predictors", "environments", "plugins", "detectors", "strategy_options"}
    assert {"er", "der", "derpp", "lwf", "ewc-online", "gem"} <= set(found["strategies"])
    assert found["strategy_options"]["lwf"]["options"] == {"lam": 1.0}
    assert "vanilla" in found["strategies"] and "cv" in found["predictors"]
    assert "synthetic" in found["environments"] and {"mlflow", "progress"} <= set(found["plugins"])
    assert {"fixed", "error-drift", "map-change"} <= set(found["detectors"])


def test_unknown_names_list_the_known_ones():
    with pytest.raises(registry.UnknownNameError, match=r"unknown strategy 'nope'; known: .*vanilla"):
        registry.get("strategies", "nope")
    with pytest.raises(registry.UnknownNameError, match="unknown strategy 'nope'"):
        strategy_parts("vanilla+nope")


def test_a_class_with_many_options_takes_them_as_one_frozen_dataclass():
    from dataclasses import dataclass

    from scl_framework.core.errors import UserError

    @dataclass(frozen=True)
    class Options:
        lam: float = 1.0
        seed: int = 0

    class Grouped:
        def __init__(self, options: Options = Options()) -> None:
            self.options = options

    assert registry.options_type(Grouped) is Options and list(registry.parameters(Grouped)) == ["lam", "seed"]
    assert registry.construct("strategy", "grouped", Grouped, {"lam": 2.0, "seed": 3}).options == Options(2.0, 3)
    with pytest.raises(UserError, match="unexpected keyword argument 'lamb'; its options: lam$"):
        registry.construct("strategy", "grouped", Grouped, {"lamb": 2.0})
    assert registry.options_type(type("Plain", (), {"__init__": lambda self, lam=1.0: None})) is None


def test_combination_parts_are_deduplicated_in_order():
    assert strategy_parts("vanilla+vanilla") == ["vanilla"]
    assert len(build_strategies("vanilla")) == 1


@pytest.mark.parametrize("argv, message", [
    (["run", "--strategy", "nope", "--predictor", "cv", "--tasks", "synthetic"], "unknown strategy 'nope'; known:"),
    (["run", "--strategy", "vanilla", "--predictor", "nope", "--tasks", "synthetic"], "unknown predictor 'nope'; known:"),
    (["run", "--strategy", "vanilla", "--predictor", "cv", "--tasks", "atlantis"], "unknown environment 'atlantis'; known:"),
    (["run", "--config", "missing.toml"], "missing.toml: configuration file not found"),
    (["run", "--agents", "0", "--tasks", "synthetic"], "--agents must be at least 1"),
])
def test_cli_errors_are_one_line(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv + ["--tracking-uri", f"sqlite:///{tmp_path}/m.db"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


PLUGIN_PYPROJECT = """
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "scl-throwaway-plugin"
version = "0.0.1"

[project.entry-points."scl_framework.plugins"]
throwaway = "scl_throwaway:Throwaway"
"""

PLUGIN_MODULE = '''
"""A plugin that writes the run's configuration next to it: proof that it was called."""
import json, os
from scl_framework.learning.hookspecs import hookimpl

class Throwaway:
    @hookimpl
    def scl_run_start(self, config):
        with open(os.environ["THROWAWAY_OUT"], "w") as f:
            json.dump(config, f)
'''


@pytest.mark.slow
def test_a_third_party_plugin_distribution_is_found_and_called(tmp_path, tiny_config):
    source = tmp_path / "src"
    source.mkdir()
    (source / "pyproject.toml").write_text(textwrap.dedent(PLUGIN_PYPROJECT))
    (source / "scl_throwaway.py").write_text(textwrap.dedent(PLUGIN_MODULE))
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(source)], check=True, capture_output=True)
    env = dict(os.environ, PYTHONPATH=str(target), THROWAWAY_OUT=str(tmp_path / "called.json"))
    listed = subprocess.run(SCL + ["list", "--json"], env=env, capture_output=True, text=True, check=True)
    assert "throwaway" in json.loads(listed.stdout)["plugins"]
    subprocess.run(SCL + ["run", "--predictor", "cv", "--strategy", "vanilla", "--tasks", "synthetic",
                          "--config", str(tiny_config), "--tracking-uri", f"sqlite:///{tmp_path}/m.db"],
                   env=env, cwd=tmp_path, check=True, capture_output=True)
    called = json.loads(Path(tmp_path / "called.json").read_text())
    assert called["strategy"] == "vanilla" and called["train.steps"] == 4
