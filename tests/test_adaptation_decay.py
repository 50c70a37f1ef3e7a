"""Adaptation that keeps a model alive: per-predictor weight-decay defaults and the dead-share warning."""
from __future__ import annotations

import json

import pytest
import torch

from scl_framework.cli.main import main
from scl_framework.core import checkpoint_io
from scl_framework.core.config import RunConfig, TrainConfig
from scl_framework.learning.trainer import adam


def test_the_decay_default_is_the_predictors_and_an_explicit_choice_wins():
    from scl_framework.core.config import resolve_decay
    from scl_framework.core import registry

    for name in ("attention", "lstm_grid", "cv"):
        default = bool(getattr(registry.get("predictors", name), "decoupled_weight_decay", False))
        model = registry.create("predictors", name)
        assert resolve_decay(RunConfig(predictor=name).train, model).decoupled_weight_decay is default
        chosen = RunConfig.resolve(None, predictor=name, train={"decoupled_weight_decay": not default})
        assert resolve_decay(chosen.train, model).decoupled_weight_decay is (not default)
    assert RunConfig().train.decoupled_weight_decay is None  # building a configuration loads no model
    params = [torch.nn.Parameter(torch.ones(3))]
    assert type(adam(params, TrainConfig(decoupled_weight_decay=True))) is torch.optim.AdamW
    assert type(adam(params, TrainConfig())) is torch.optim.Adam  # unresolved: the paper's coupled L2


def test_the_session_resolves_the_default_before_anything_records_the_configuration(tracking_uri):
    from scl_framework.drivers.session import Session

    config = RunConfig(predictor="cv", tasks=["synthetic"])
    session = Session(config, {"tracking_uri": tracking_uri})
    assert session.config.flat()["train.decoupled_weight_decay"] is False
    assert session.tracked_config(session.config.flat())["train.decoupled_weight_decay"] is False  # what drivers record
    assert config.train.decoupled_weight_decay is None  # the caller's configuration is left as it was


def test_warning_only_above_the_threshold():
    assert checkpoint_io.dead_share_warning(0.0) is None
    assert checkpoint_io.dead_share_warning(checkpoint_io.DEAD_WARN) is None
    line = checkpoint_io.dead_share_warning(0.5)
    assert line.startswith("warning: 50.0%") and "\n" not in line


@pytest.mark.slow
def test_a_run_whose_model_has_zeroed_weights_says_so(tmp_path, tiny_config, tracking_uri, capsys):
    from scl_framework.predictors.attention import AttentionOptions, AttentionPredictor

    model = AttentionPredictor(AttentionOptions(checkpoint=None))
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
    model.save(tmp_path / "zero.pt")
    config = tmp_path / "zero.toml"
    config.write_text(tiny_config.read_text().replace("[train]", f'[predictor_options]\ncheckpoint = "{tmp_path / "zero.pt"}"\n'
                                                                   "[train]"))
    with pytest.warns(UserWarning, match="dead network"):  # loading says so too
        assert main(["run", "--predictor", "attention", "--tasks", "synthetic", "--config", str(config),
                     "--tracking-uri", tracking_uri, "--json", str(tmp_path / "r.json")]) == 0
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["dead_share"] > checkpoint_io.DEAD_WARN
    warnings = [line for line in capsys.readouterr().out.splitlines() if "zero or subnormal after adaptation" in line]
    assert len(warnings) == 1 and warnings[0].startswith("warning: ")


def test_shrunk_share_counts_weights_that_lost_nine_tenths():
    start = {"w": torch.ones(10, 2), "bias": torch.ones(4)}
    end = {"w": torch.cat([torch.full((3, 2), 0.05), torch.full((7, 2), -0.5)]), "bias": torch.zeros(4)}
    assert checkpoint_io.shrunk_share(start, end) == 0.3  # biases are not weight matrices
    assert not hasattr(checkpoint_io, "shrunk_share_warning")  # a key of the run result, no warning: the paper's
    # coupled L2 shrinks most weights in every default run (docs/predictors.md, "Online weight decay")
