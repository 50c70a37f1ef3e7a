"""Start-up: the command line is built, and ``scl list`` answers, without importing torch or MLflow."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from scl_framework.cli.commands._common import announce
from scl_framework.cli.main import build_parser, main
from scl_framework.core import registry
from scl_framework.core.config import RunConfig
from scl_framework.learning import factories

HEAVY = ("torch", "tensordict", "torchrl", "mlflow", "tqdm", "matplotlib", "scipy", "pyrvo")


def imported_after(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; which heavy and registered modules it imported, and its output."""
    probe = (f"import io, json, sys, contextlib\nout = io.StringIO()\nwith contextlib.redirect_stdout(out):\n"
             + "".join(f"    {line}\n" for line in code.splitlines())
             + f"heavy = [m for m in {HEAVY!r} if m in sys.modules]\n"
             "built_ins = sorted(m for m in sys.modules if m.startswith(('scl_framework.strategies.', "
             "'scl_framework.predictors.', 'scl_framework.environments.')))\n"
             "print(json.dumps({'heavy': heavy, 'built_ins': built_ins, 'out': out.getvalue()}))\n")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_building_the_command_line_imports_no_heavy_module():
    found = imported_after("from scl_framework.cli.main import build_parser\nbuild_parser()")
    assert found["heavy"] == [] and found["built_ins"] == []


def test_the_hookspecs_import_no_torch_and_keep_their_argument_names():
    found = imported_after("from scl_framework.learning import factories\nfactories.plugin_manager([])")
    assert found["heavy"] == []
    hooks = factories.plugin_manager([]).hook  # pluggy reads the argument names, not the annotations
    assert hooks.scl_after_task.spec.argnames == ("task", "model", "task_data", "loss_fn")
    assert hooks.scl_before_step.spec.argnames == ("task", "model", "gradients")
    assert hooks.scl_task_end.spec.argnames == ("task", "results")


def test_scl_list_reads_names_without_importing_what_they_name():
    found = imported_after("from scl_framework.cli.main import main\nmain(['list', '--json'])")
    assert found["heavy"] == [] and found["built_ins"] == []
    listed = json.loads(found["out"])
    assert list(listed) == ["strategies", "predictors", "environments", "plugins", "detectors", "strategy_options"]
    # the same names, in the same order, as loading every entry point gives
    options = listed.pop("strategy_options")
    assert listed == {kind: sorted(registry._discover(kind)) for kind in registry.GROUPS}
    # and the options read from the sources are those of the loaded classes
    from scl_framework.learning.strategy_options import own_options

    assert list(options) == listed["strategies"]
    for name in ("lwf", "derpp", "ewc-online", "gem", "er", "der", "vanilla"):
        assert options[name]["options"] == own_options(registry.get("strategies", name)), name
    assert options["scl"]["options"]["ewc.lam"] == 1e6 and options["lwf"]["summary"]


def test_a_broken_installed_plugin_still_fails_the_command_line_in_one_line(monkeypatch, capsys):
    class BadPlugin:
        def scl_after_tsk(self, task):
            pass

    loaded = {kind: dict(registry._discover(kind)) for kind in registry.GROUPS}
    loaded["plugins"]["bad"] = BadPlugin
    monkeypatch.setattr(registry, "_discover", lambda kind: loaded[kind])
    monkeypatch.setattr(registry, "_entry_point_names", lambda: {k: tuple(sorted(v)) for k, v in loaded.items()})
    assert main(["list"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    [line] = captured.err.strip().splitlines()
    assert "BadPlugin" in line and "scl_after_tsk" in line and "scl_after_task" in line


def test_the_first_line_of_a_run_says_what_runs_before_anything_heavy(capsys):
    args = build_parser().parse_args(["run", "--strategy", "scl"])
    config = RunConfig.resolve(None, strategy=args.strategy)
    line = announce(args, config)
    assert line == "scl run: lstm_grid / scl on square,obstacle,hall, budget quick (50 steps per task), seed 0, cpu"
    assert capsys.readouterr().out == line + "\n"
    found = imported_after("from scl_framework.cli.main import build_parser\n"
                           "from scl_framework.cli.commands._common import announce\n"
                           "from scl_framework.core.config import RunConfig\n"
                           "announce(build_parser().parse_args(['stream', '--tracks', 'a.csv']), "
                           "RunConfig.resolve(None, tasks=['a-t0']))")
    assert found["heavy"] == [] and found["out"].startswith("scl stream: lstm_grid / vanilla on a-t0, ")


@pytest.mark.parametrize("argv, line", [
    (["demo"], "scl demo: quick reproduction, 8 methods x 4 orders x 2 seeds = 64 cells, local backend, out demo/"),
    (["reproduce", "--methods", "vanilla,scl", "--orders", "square,hall;hall,square", "--seeds", "3",
      "--agents", "10", "--workers", "2"],
     "scl reproduce: paper reproduction, 2 methods x 2 orders x 3 seeds = 12 cells, 10 agents, local backend, "
     "out reproduction/"),
    (["reproduce", "--report-only", "--out", "r"], "scl reproduce: report on the finished cells in r/cells"),
])
def test_the_first_line_of_a_reproduction(argv, line, capsys):
    assert announce(build_parser().parse_args(argv)) == line
    assert capsys.readouterr().out == line + "\n"
