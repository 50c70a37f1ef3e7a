"""One plugin set per command: each plugin is built once, adds its flags once and receives their values."""
from __future__ import annotations

import json

from scl_framework.cli.main import main
from scl_framework.learning import factories


class FlagPlugin:
    """A third-party plugin with a flag of its own; records what it is given."""

    built: list["FlagPlugin"] = []

    def __init__(self) -> None:
        FlagPlugin.built.append(self)
        self.options: list[dict] = []
        self.runs = 0

    def scl_add_options(self, parser, command: str) -> None:
        parser.add_argument("--greeting", default="hello", help="what the plugin says")

    def scl_configure(self, options) -> None:
        self.options.append(dict(options))

    def scl_run_start(self) -> None:
        self.runs += 1


def test_the_plugin_that_adds_an_option_receives_its_value_once_built_and_configured(tmp_path, monkeypatch,
                                                                                     tiny_config):
    FlagPlugin.built = []
    monkeypatch.setattr(factories, "build_plugins", lambda names=None: [FlagPlugin()])
    out = tmp_path / "r.json"
    assert main(["run", "--predictor", "cv", "--strategy", "vanilla", "--tasks", "synthetic", "--config",
                 str(tiny_config), "--json", str(out), "--greeting", "bonjour"]) == 0
    assert json.loads(out.read_text())["predictor"] == "cv"
    [plugin] = FlagPlugin.built  # once per command, however many sub-command parsers took its flag
    assert plugin.options == [{"greeting": "bonjour"}]  # its own flag's value, none of the command's
    assert plugin.runs == 1  # the object that added the flag is the one the run's session used
