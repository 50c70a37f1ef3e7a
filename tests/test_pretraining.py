"""Pre-training: a fresh model that can learn, a state file that resumes, no dead checkpoints, LOO."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import torch

import scl_framework
from scl_framework.cli.main import main
from scl_framework.core import checkpoint_io, schema
from scl_framework.core.errors import UserError
from scl_framework.drivers.pretraining import (PRETRAIN, PretrainSpec, WeightAverage, augmented, backwards,
                                               fresh_predictor, save_pretrained, scene_examples)
from scl_framework.sources.eth_ucy import load_scene
from scl_framework.experiments.loo import FOLDS, VALIDATION, fold_scenes, loo_markdown
from scl_framework.learning.metrics import prediction_loss
from scl_framework.predictors.lstm_grid import LSTMGrid

CHECKPOINTS = Path(scl_framework.__file__).parent / "data" / "checkpoints"


def write_scene(path: Path, walkers) -> Path:
    rows = []
    for ped, (x0, y0, vx, vy, turn) in enumerate(walkers):
        x, y = x0, y0
        for k in range(40):  # 16 s, every 0.4 s; a slow turn so that there is something to learn
            rows.append(f"{10 * k}\t{ped}\t{x:.3f}\t{y:.3f}")
            vx, vy = vx - turn * vy * 0.4, vy + turn * vx * 0.4
            x, y = x + 0.4 * vx, y + 0.4 * vy
    path.write_text("\n".join(rows) + "\n")
    return path


def scenes(directory: Path) -> Path:
    write_scene(directory / "a.txt", [(0, 0, 1.2, 0.0, 0.05), (10, -5, -0.3, 0.9, -0.05), (-8, 4, 0.7, -0.7, 0.0)])
    write_scene(directory / "b.txt", [(0, 3, 1.0, 0.2, 0.04), (5, -5, -0.5, 0.8, 0.0)])
    write_scene(directory / "c.txt", [(1, 1, 0.9, -0.2, -0.04), (4, 2, -0.6, -0.6, 0.02)])
    return directory


def pretrain_args(data: Path, out: Path, epochs: int, *extra: str) -> list[str]:
    return ["pretrain", "--data", str(data), "--scenes", "a", "--val-scenes", "b", "--test-scenes", "c",
            "--epochs", str(epochs), "--stride", "2", "--encoder-steps", "1", "--threads", "1", "--out", str(out),
            "--schedule", "constant",
            "--tracking-uri", f"sqlite:///{out.parent / 'mlflow.db'}", *extra]


def test_every_parameter_of_a_fresh_lstm_grid_gets_a_gradient(tmp_path):
    """A zero last layer would pass no gradient to the layers before it (the old checkpoint died so)."""
    model, _ = fresh_predictor("lstm_grid", seed=0, encoder_steps=1)
    examples, _ = scene_examples(scenes(tmp_path), ["a"], model.feature_extractors(), stride=2)
    prediction_loss(model, examples[:8]).mean().backward()
    silent = [name for name, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not silent


def test_a_fresh_residual_model_starts_at_constant_velocity(tmp_path):
    model, _ = fresh_predictor("lstm_grid", seed=0, encoder_steps=1)
    examples, _ = scene_examples(scenes(tmp_path), ["a"], model.feature_extractors(), stride=2)
    with torch.no_grad():
        pred = model(examples.exclude(schema.PRED)).get(schema.PRED_VEL)
    cv = examples.get(schema.OBS_VEL).unsqueeze(-2).expand_as(pred)
    assert 0 < float((pred - cv).abs().max()) < 0.05  # m/s: near CV, not exactly (the last layer is alive)


def test_pretraining_config_decouples_weight_decay():
    from scl_framework.learning.trainer import adam

    parameters = [torch.nn.Parameter(torch.ones(3))]
    assert isinstance(adam(parameters, PRETRAIN), torch.optim.AdamW)
    assert type(adam(parameters, PRETRAIN.__class__())) is torch.optim.Adam  # the paper's online optimiser


def test_a_dead_network_is_not_written_and_loading_one_warns(tmp_path):
    model = LSTMGrid(checkpoint=None)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.mul_(1e-40)  # subnormal, as the old shipped checkpoint
    with pytest.raises(UserError, match="zero or subnormal"):
        save_pretrained(model, tmp_path / "dead.pt")
    assert not (tmp_path / "dead.pt").exists()
    model.save(tmp_path / "dead.pt")  # written past the guard, as an old checkpoint was
    with pytest.warns(UserWarning, match="dead network"):
        LSTMGrid(checkpoint=tmp_path / "dead.pt")


def test_dead_share_counts_zeros_and_subnormals_only():
    state = {"a": torch.tensor([0.0, 1e-40, 1.0, -2.0]), "steps": torch.tensor([3, 0])}
    assert checkpoint_io.dead_share(state) == 0.5


@pytest.mark.parametrize("path", sorted(CHECKPOINTS.glob("*.pt")), ids=lambda p: p.name)
def test_shipped_checkpoints_are_alive(path):
    data = torch.load(path, weights_only=True)
    assert checkpoint_io.dead_share(data["model"]) < 0.01


def test_augmented_scenes_are_scaled_and_played_backwards_consistently(tmp_path):
    frames = load_scene(write_scene(tmp_path / "a.txt", [(0, 0, 1.2, 0.0, 0.05), (10, -5, -0.3, 0.9, -0.05)]))
    versions = augmented(frames, mirror=True, scales=(0.5, 2.0), reverse=True)
    assert len(versions) == 2 * 3 * 2
    fast = versions[5]  # [scene, mirror, x0.5 of both, x2 of both]: the mirror image, scaled by 2
    assert torch.allclose(torch.as_tensor(fast[5].positions), torch.as_tensor(frames[5].positions * [2.0, -2.0]))
    reverse = backwards(frames)
    assert [f.time for f in reverse] == pytest.approx([frames[-1].time + frames[0].time - f.time for f in frames[::-1]])
    last, checked = {}, 0
    for frame in reverse:  # velocities are the backward differences of the reversed tracks, as the loader's
        for track, position, velocity in zip(frame.ids.tolist(), frame.positions, frame.velocities):
            if track in last:
                assert velocity == pytest.approx((position - last[track]) / 0.2, abs=1e-9)
                checked += 1
            last[track] = position
    assert checked > 100


def test_weight_average_follows_the_weights_and_is_applied_only_inside_its_block():
    model = torch.nn.Linear(2, 1)
    average = WeightAverage(0.5)
    average.attach(model)
    start = model.weight.detach().clone()
    with torch.no_grad():
        model.weight.add_(2.0)
    average.scl_after_batch()
    assert torch.allclose(average.shadow["weight"], start + 1.0)  # halfway: decay 0.5
    with average.applied():
        assert torch.allclose(model.weight, start + 1.0)
    assert torch.allclose(model.weight, start + 2.0)


def test_the_state_files_fingerprint_follows_the_scenes_contents_not_the_data_folders_path(tmp_path):
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    scenes(here)
    for path in here.glob("*.txt"):
        (there / path.name).write_bytes(path.read_bytes())

    def fingerprint(data: Path) -> str:
        return PretrainSpec("lstm_grid", str(data), ("a",), ("b",), 2).fingerprint()

    assert fingerprint(here) == fingerprint(there)  # copied elsewhere: the state file continues
    rows = (there / "a.txt").read_text().splitlines()
    (there / "a.txt").write_text("\n".join(rows[:-1]) + "\n")  # one row fewer: another training file
    assert fingerprint(here) != fingerprint(there)


def test_pretrain_names_a_bad_scale(tmp_path, capsys):
    assert main(pretrain_args(scenes(tmp_path), tmp_path / "m.pt", 1, "--scales", "0.75,fast")) == 2
    assert "--scales" in capsys.readouterr().err and not (tmp_path / "m.pt").exists()


def test_test_scenes_cannot_be_trained_or_validated_on(tmp_path, capsys):
    data = scenes(tmp_path)
    assert main(["pretrain", "--data", str(data), "--scenes", "a", "--val-scenes", "c", "--test-scenes", "c",
                 "--epochs", "1", "--out", str(tmp_path / "m.pt")]) == 2
    assert "c are test scenes" in capsys.readouterr().err and not (tmp_path / "m.pt").exists()


@pytest.mark.slow
def test_resumed_pretraining_ends_where_an_uninterrupted_run_ends(tmp_path, capsys):
    (tmp_path / "data").mkdir()
    data = scenes(tmp_path / "data")
    whole, split = tmp_path / "whole" / "m.pt", tmp_path / "split" / "m.pt"
    recipe = ("--average", "0.9", "--option", "social_scale=0.25")  # the weight average resumes too
    assert main(pretrain_args(data, whole, 3, *recipe, "--json", str(tmp_path / "whole.json"))) == 0
    assert main(pretrain_args(data, split, 1, *recipe)) == 0
    assert main(pretrain_args(data, split, 3, *recipe, "--resume", "--json", str(tmp_path / "split.json"))) == 0
    first, second = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("whole", "split"))
    assert first["options.social_scale"] == 0.25 and first["average"] == 0.9
    assert torch.load(whole, weights_only=True)["options"]["social_scale"] == 0.25
    assert second["resumed_from_epoch"] == 1 and first["resumed_from_epoch"] == 0
    assert [h["val_ade"] for h in first["history"]] == pytest.approx([h["val_ade"] for h in second["history"]])
    a, b = (torch.load(p, weights_only=True)["model"] for p in (whole, split))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert main(pretrain_args(data, split, 4, *recipe, "--resume", "--lr", "1e-4")) == 2
    assert "another pre-training configuration" in capsys.readouterr().err
    cosine = pretrain_args(data, tmp_path / "cosine" / "m.pt", 1)
    cosine[cosine.index("constant")] = "cosine"
    assert main(cosine) == 0  # a cosine schedule depends on the number of epochs: a longer run is another one
    assert main([*cosine[:cosine.index("--epochs") + 1], "2", *cosine[cosine.index("--epochs") + 2:], "--resume"]) == 2
    assert "another pre-training configuration" in capsys.readouterr().err


@pytest.mark.slow
def test_pretraining_killed_mid_run_continues_from_its_last_epoch(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    scenes(data)
    out = tmp_path / "kill" / "m.pt"
    state = out.with_suffix(".state.pt")
    env = {**os.environ, "MLFLOW_DISABLE_TELEMETRY": "true"}
    process = subprocess.Popen([sys.executable, "-m", "scl_framework.cli.main", *pretrain_args(data, out, 40)],
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not state.exists() and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert state.exists() and not out.exists()
    done = checkpoint_io.load(state)["tasks_learned"]  # epochs
    assert 1 <= done < 40
    assert main(pretrain_args(data, out, done + 1, "--resume", "--json", str(tmp_path / "r.json"))) == 0
    summary = json.loads((tmp_path / "r.json").read_text())
    assert summary["resumed_from_epoch"] == done and len(summary["history"]) == done + 1


def test_loo_folds_hold_out_each_scene_and_validate_on_zara3():
    assert set(FOLDS) == {"ETH", "HOTEL", "UNIV", "ZARA1", "ZARA2"}
    for fold, test in FOLDS.items():
        train = fold_scenes(fold)
        assert not set(train) & set(test) and not set(train) & set(VALIDATION)
        assert set(train) | set(test) == {s for scenes in FOLDS.values() for s in scenes}
    assert FOLDS["UNIV"] == ("students001", "students003", "uni_examples")


def test_loo_means_and_paired_changes_come_from_the_folds_replicates():
    import numpy as np

    from scl_framework.experiments.loo import _versus, mean_rows

    cv_reps = {"ETH": np.array([0.20, 0.22, 0.18]), "HOTEL": np.array([0.40, 0.44, 0.36])}
    replicates, rows = {}, []
    for fold, ade in (("ETH", 0.2), ("HOTEL", 0.4)):
        replicates[fold, "cv"] = (cv_reps[fold], 2 * cv_reps[fold])
        cv = {"fold": fold, "predictor": "cv", "ade": ade, "fde": 2 * ade, "n": 10,
              "ade_ci": [ade - 0.02, ade + 0.02], "fde_ci": [2 * ade - 0.04, 2 * ade + 0.04],
              "n_windows": 10, "n_pedestrians": 3}
        rows.append(cv)
        replicates[fold, "lstm_grid"] = (0.5 * cv_reps[fold], 1.5 * cv_reps[fold])  # half the ADE, 3/4 of the FDE
        model = {**cv, "predictor": "lstm_grid", "ade": 0.5 * ade, "fde": 1.5 * ade}
        rows.append(model | _versus(model, cv, replicates[fold, "lstm_grid"], replicates[fold, "cv"]))
    assert rows[1]["ade_vs_cv"] == pytest.approx(-0.5) and rows[1]["fde_vs_cv_ci"] == pytest.approx([-0.25, -0.25])
    means = mean_rows(rows, replicates, ["ETH", "HOTEL"])
    assert [m["predictor"] for m in means] == ["cv", "lstm_grid"] and means[0]["ade"] == pytest.approx(0.3)
    assert means[1]["ade_vs_cv"] == pytest.approx(-0.5) and means[1]["ade_vs_cv_ci"] == pytest.approx([-0.5, -0.5])
    assert means[0]["ade_ci"][0] < 0.3 < means[0]["ade_ci"][1]
    table = loo_markdown(rows + means)
    assert "| ETH | 10 | 0.200 / 0.400 [0.18-0.22 / 0.36-0.44] | 0.100 / 0.300 [0.18-0.22 / 0.36-0.44] |" in table
    assert "| mean of scenes | -50.0 % [-50.0, -50.0] / -25.0 % [-25.0, -25.0] |" in table
    # a predictor without every fold has no mean
    assert [m["predictor"] for m in mean_rows(rows[:3], replicates, ["ETH", "HOTEL"])] == ["cv"]


@pytest.mark.slow
def test_loo_trains_per_fold_and_writes_a_table_that_resumes(tmp_path):
    from scl_framework.experiments.loo import run_loo
    from scl_framework.experiments.recipe import ProtocolSpec

    data = tmp_path / "data"
    data.mkdir()
    for index, scene in enumerate(s for files in FOLDS.values() for s in files + VALIDATION):
        write_scene(data / f"{scene}.txt", [(index, 0, 1.0, 0.1 * index, 0.03), (0, index, -0.8, 0.5, -0.02)])
    recipe = {"epochs": 1, "stride": 4}
    rows = run_loo(["cv", "lstm_grid"], str(data), ProtocolSpec(tmp_path / "loo", recipe, ("ETH", "UNIV"),
                                                                encoder_steps=1))
    assert [(r["fold"], r["predictor"]) for r in rows] == [("ETH", "cv"), ("ETH", "lstm_grid"),
                                                           ("UNIV", "cv"), ("UNIV", "lstm_grid"),
                                                           ("mean of scenes", "cv"), ("mean of scenes", "lstm_grid")]
    learned = rows[1]
    assert learned["ade_ci"][0] <= learned["ade"] <= learned["ade_ci"][1]
    assert learned["ade_vs_cv"] == pytest.approx(learned["ade"] / rows[0]["ade"] - 1)
    assert "ade_vs_cv" in rows[-1] and "ade_vs_cv" not in rows[-2]
    assert rows[1]["best_epoch"] == 1 and rows[0]["best_epoch"] is None
    assert rows[2]["counts"].keys() == {"students001", "students003", "uni_examples"}
    assert (tmp_path / "loo" / "eth-lstm_grid.pt").is_file()
    assert "| UNIV |" in (tmp_path / "loo" / "loo.md").read_text()
    again = run_loo(["cv", "lstm_grid"], str(data), ProtocolSpec(tmp_path / "loo", recipe, ("ETH",), resume=True,
                                                                 encoder_steps=1))  # nothing retrained, same numbers
    assert again[1]["ade"] == pytest.approx(rows[1]["ade"])
