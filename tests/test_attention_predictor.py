"""The attention predictor: size, CV-like start that still learns, streaming = batch, checkpoints,
per-example gradients, and every built-in strategy and the CLI around it."""
from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from scl_framework.core import registry, schema
from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT
from scl_framework.drivers.sequence import run_sequence
from scl_framework.drivers.serving import StreamingPredictor
from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.per_example import made_of_linear_maps, mean_gradient_statistic
from scl_framework.core.config import RunConfig
from scl_framework.learning.trainer import TrainConfig
from scl_framework.pipeline.aggregation import aggregate
from scl_framework.predictors import attention
from scl_framework.predictors.attention import AttentionOptions, AttentionPredictor
from scl_framework.predictors.cv import ConstantVelocity
from scl_framework.predictors.lstm_grid import LSTMGrid
from scl_framework.sources.environment import build_environment

SMALL = dict(dim=16, heads=2, layers=2, ff=16, head=16, neighbours=2, history=4)


def batch(B: int = 3, T: int = 7, neighbours: int = 2, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        ("obs", "vel"): torch.randn(B, T, 2, generator=g),
        ("obs", "grid"): torch.randn(B, T, 64, generator=g),
        ("obs", "social"): torch.randn(B, T, neighbours, 4, generator=g),
        ("target", "vel"): torch.randn(B, T, 15, 2, generator=g),
    }, batch_size=[B])


def perturbed(model: AttentionPredictor, scale: float = 0.2) -> AttentionPredictor:
    """Weights well away from the near-CV start, so that every part of the network matters."""
    with torch.no_grad():
        for p in model.parameters():
            p.add_(scale * torch.randn_like(p))
    return model


def step_obs(td: TensorDict, t: int) -> TensorDict:
    """The frame-level observations [n] of step t of windows [B, T]."""
    obs = td.exclude("target")
    return TensorDict({key: obs.get(key)[:, t] for key in obs.keys(True, True)}, batch_size=td.batch_size)


def test_default_size_is_under_a_million_parameters_and_a_fresh_model_is_near_cv():
    torch.manual_seed(0)
    model = AttentionPredictor(AttentionOptions(None))
    assert sum(p.numel() for p in model.parameters()) <= 1_000_000
    assert not any(name.startswith("encoder") for name in model.state_dict())
    td = batch(neighbours=5)
    pred = model(td.clone()).get(schema.PRED_VEL)
    assert pred.shape == (3, 7, 15, 2)
    cv = ConstantVelocity()(td.clone()).get(schema.PRED_VEL)
    assert (pred - cv).abs().max() < 0.05  # m/s: the small last layer, not zero


def test_every_parameter_gets_a_gradient_on_a_fresh_model_before_and_after_one_step():
    """The lesson of the dead lstm_grid checkpoint: a CV start must not block gradients."""
    torch.manual_seed(1)
    model = AttentionPredictor(AttentionOptions(None))
    td = batch(neighbours=5)
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3, weight_decay=5e-4)
    for _ in range(2):
        optimizer.zero_grad()
        prediction_loss(model, td).mean().backward()
        dead = [name for name, p in model.named_parameters() if p.grad is None or not p.grad.abs().max() > 0]
        assert dead == []
        optimizer.step()


@pytest.mark.parametrize("options", [SMALL, {**SMALL, "grid": False}, {**SMALL, "frame": "world"}])
@pytest.mark.parametrize("T", [3, 9])  # shorter and longer than the history window (4)
def test_streaming_steps_equal_the_batch_forward(options, T):
    torch.manual_seed(2)
    model = perturbed(AttentionPredictor(AttentionOptions(None, **options))).eval()
    td = batch(B=2, T=T)
    if not options.get("grid", True):
        td = td.exclude(("obs", "grid"))
    window = model(td.clone()).get(schema.PRED_VEL)
    state = None
    for t in range(T):
        pred, state = model.step(step_obs(td, t), state)
        torch.testing.assert_close(pred, window[:, t], rtol=1e-5, atol=1e-5)


def test_live_predictions_equal_the_batch_forward_on_the_aggregated_windows():
    """The framework's own path: frames of a simulated hall (map, neighbours) -> features ->
    StreamingPredictor per track id, against the forward over the examples aggregated from the same
    frames, at each window's last step (where the window holds the whole history the model sees)."""
    torch.manual_seed(3)
    model = perturbed(AttentionPredictor(AttentionOptions(None, **SMALL))).eval()
    frames = list(build_environment("hall", agents=5, seed=1).frames(8.0))
    examples = aggregate(frames, model.feature_extractors(), stride=3)
    assert len(examples) > 5
    with torch.no_grad():
        batch_pred = model(examples.clone()).get(schema.PRED_VEL)[:, -1]
    stream, live = StreamingPredictor(model), {}
    for frame in frames:
        pred = stream(frame)
        for row, agent in enumerate(frame.ids.tolist()):
            live[(agent, round(frame.time / DT))] = pred[row]
    last = examples.get(schema.OBS_VEL).shape[1] - 1
    for i in range(len(examples)):
        key = (int(examples.get(schema.META_AGENT)[i]), round(float(examples.get(schema.META_TIME)[i]) / DT) + last)
        torch.testing.assert_close(live[key], batch_pred[i], rtol=1e-4, atol=1e-5)


def test_checkpoint_round_trip_loads_with_weights_only(tmp_path):
    torch.manual_seed(4)
    model = perturbed(AttentionPredictor(AttentionOptions(None, **SMALL)))
    path = model.save(tmp_path / "a.pt", seed=4)
    data = torch.load(path, weights_only=True)
    assert set(data) == {"options", "model", "encoder", "meta"} and data["meta"] == {"seed": 4}
    loaded = AttentionPredictor(AttentionOptions(path))
    assert loaded.options == model.options
    td = batch()
    assert torch.equal(loaded(td.clone()).get(schema.PRED_VEL), model(td.clone()).get(schema.PRED_VEL))
    assert all(torch.equal(a, b) for a, b in zip(loaded.encoder.state_dict().values(),
                                                  model.encoder.state_dict().values()))
    no_grid = AttentionPredictor(AttentionOptions(None, **{**SMALL, "grid": False})).save(tmp_path / "g.pt")
    assert "encoder" not in torch.load(no_grid, weights_only=True)
    assert AttentionPredictor(AttentionOptions(str(no_grid))).in_keys == [schema.OBS_VEL, ("obs", "social")]


def test_bad_checkpoints_and_options_are_one_line_user_errors(tmp_path, monkeypatch):
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    path = AttentionPredictor(AttentionOptions(None, **SMALL)).save(tmp_path / "a.pt")
    lstm_grid = LSTMGrid(None, ego=4, grid=8, social=8, joint=16, head=16).save(tmp_path / "lstm_grid.pt")
    monkeypatch.setattr(attention, "DEFAULT_CHECKPOINT", tmp_path / "missing" / "attention.pt")
    bad = tmp_path / "bad.pt"
    for make, match in [(lambda: AttentionPredictor(AttentionOptions(bad)), "not an attention checkpoint"),
                        (lambda: AttentionPredictor(AttentionOptions(tmp_path / "nope.pt")), "not found"),
                        (lambda: AttentionPredictor(AttentionOptions(lstm_grid)), "not attention's"),
                        (lambda: AttentionPredictor(), "no attention checkpoint is shipped yet"),
                        (lambda: AttentionPredictor(AttentionOptions(path, dim=32)), "does not fit the options"),
                        (lambda: AttentionPredictor(AttentionOptions(None, dim=30, heads=4)), "multiple of heads"),
                        (lambda: AttentionPredictor(AttentionOptions(None, frame="map")), "frame must be one of"),
                        (lambda: registry.create("predictors", "attention", {"colour": "red"}), "colour")]:
        with pytest.raises(UserError, match=match) as error:
            make()
        assert "\n" not in str(error.value)
    assert registry.create("predictors", "attention", {"checkpoint": "none", **SMALL}).options["dim"] == 16


@pytest.mark.parametrize("method", ["activations", "vmap"])
def test_per_example_gradients_equal_the_loop(method, one_thread, same_statistic):
    """EWC's Fisher and MAS's importances: the fast paths are exact on this model."""
    torch.manual_seed(5)
    model = perturbed(AttentionPredictor(AttentionOptions(None, **SMALL)))
    assert made_of_linear_maps(model.vmappable())  # "auto" takes the activations path
    data = batch(B=5, T=6)
    fast = mean_gradient_statistic(model, data, prediction_loss, torch.square, method, chunk=2)
    assert fast.keys() == dict(model.named_parameters()).keys()
    same_statistic(fast, mean_gradient_statistic(model, data, prediction_loss, torch.square, "loop"))


def test_it_learns_a_handful_of_examples(one_thread, losses_after_training):
    torch.manual_seed(6)
    model = AttentionPredictor(AttentionOptions(None, **SMALL))
    first, last = losses_after_training(model, batch(B=4, T=5, seed=7))
    assert last < 0.5 * first


def sequence(strategy: str):
    """Two tiny synthetic tasks with ``strategy`` and a small fresh attention model."""
    return run_sequence(RunConfig(predictor="attention", strategy=strategy, tasks=["synthetic", "synthetic"],
                                  task_length=16.0, val_size=8, stride=5, plugins=[],
                                  predictor_options={"checkpoint": "none", **SMALL},
                                  train=TrainConfig(steps=3, batch_size=8, eval_every=0)))


def finite_errors(result: dict) -> bool:
    """Every ADE after every task (a list per task) is a real, plausible number of metres."""
    return all(0 < ade < 10 for row in result["ade"] for ade in row)


@pytest.mark.parametrize("strategy", registry.names("strategies") + ["ewc+coreset", "si+coreset"])
def test_every_built_in_strategy_runs_a_sequence(strategy, caplog):
    result = sequence(strategy).result
    assert result["strategy"] == strategy and finite_errors(result)
    assert "per-example gradients" not in caplog.text  # EWC, MAS: the activations path, no fallback


def test_the_live_learner_serves_and_adapts_it_on_a_simulated_map(learns_one_task_live):
    env = build_environment("square", agents=4, seed=3)
    config = RunConfig(predictor="attention", strategy="ewc+coreset", predictor_options={"checkpoint": None, **SMALL},
                       task_length=8.0, strategy_options={"coreset": {"size": 20, "update": 5}}, plugins=[],
                       train=TrainConfig(steps=2, eval_every=0))
    learns_one_task_live(config, env)


ATTENTION_OPTIONS = "[predictor_options]\n" + "".join(
    f"{k} = {v}\n" for k, v in {"checkpoint": '"none"', **SMALL}.items())
"""A small fresh attention model, appended to the tiny run configuration (TOML has no None: "none")."""


@pytest.mark.slow
def test_scl_run_stream_and_evaluate_take_it_by_name(tmp_path, tiny_toml, tracker, straight_scene):
    from scl_framework.cli.main import main

    (tmp_path / "tiny.toml").write_text(tiny_toml + ATTENTION_OPTIONS)
    tracking = ["--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"]
    assert main(["run", "--predictor", "attention", "--strategy", "scl", "--tasks", "square,hall", "--config",
                 str(tmp_path / "tiny.toml"), "--json", str(tmp_path / "run.json"), *tracking]) == 0
    result = json.loads((tmp_path / "run.json").read_text())
    assert result["predictor"] == "attention" and finite_errors(result)

    tracker.write(tmp_path / "a.csv", seconds=40)
    tracker.write(tmp_path / "b.csv", seconds=40, agents=2)
    assert main(["stream", "--tracks", f"{tmp_path / 'a.csv'},{tmp_path / 'b.csv'}", "--columns", tracker.columns,
                 "--time-unit", "ms", "--predictor", "attention", "--strategy", "ewc", "--config",
                 str(tmp_path / "tiny.toml"), "--json", str(tmp_path / "stream.json"), *tracking]) == 0
    result = json.loads((tmp_path / "stream.json").read_text())
    assert result["predictor"] == "attention" and result["tasks"] == ["a", "b"] and finite_errors(result)

    fresh = AttentionPredictor(AttentionOptions(None, **SMALL))
    checkpoint = fresh.save(tmp_path / "fresh.pt")  # near CV: exact on lines
    assert main(["evaluate", "--predictor", "attention", "--checkpoint", str(checkpoint), "--data",
                 str(straight_scene(tmp_path)), "--scenes", "line", "--json", str(tmp_path / "e.json"),
                 *tracking]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["ade"] < 0.05


def test_it_is_listed_by_scl_list_json(capsys):
    from scl_framework.cli.main import main

    assert main(["list", "--json"]) == 0
    assert "attention" in json.loads(capsys.readouterr().out)["predictors"]


@pytest.mark.slow
def test_a_tiny_reproduction_with_it(tmp_path, tracking_uri, tiny_run, tiny_job):
    """``scl reproduce --predictor attention`` as an API call (the CLI has no predictor options: it
    starts from the shipped checkpoint, so here a fresh model through ``run_options``)."""
    from scl_framework.experiments.reproduce import reproduce

    run_options = {**tiny_run, "predictor_options": {"checkpoint": "none", **SMALL}}
    data = reproduce(tiny_job(tmp_path, tracking_uri, predictor="attention", methods=["cv", "ewc"],
                              run_options=run_options))
    assert {row["method"] for row in data["rows"]} == {"cv", "ewc"}
    assert (tmp_path / "reproduction.json").is_file()
