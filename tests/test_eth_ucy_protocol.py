"""The standard ETH/UCY benchmark: strict windows, best-of-K, per-fold pre-training, recipes in the JSON."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from scl_framework.cli.main import main
from scl_framework.core import registry
from scl_framework.experiments import eth_ucy_protocol as bench


def write_walkers(path: Path, walkers, frames: int = 30, offset: int = 0) -> Path:
    """Walkers on slow turns, one annotation every 0.4 s (10 frame ids)."""
    rows = []
    for ped, (x0, y0, vx, vy, turn) in enumerate(walkers):
        x, y = x0, y0
        for k in range(frames):
            rows.append(f"{10 * (k + offset)}\t{ped}\t{x:.4f}\t{y:.4f}")
            vx, vy = vx - turn * vy * 0.4, vy + turn * vx * 0.4
            x, y = x + 0.4 * vx, y + 0.4 * vy
    path.write_text("\n".join(rows) + "\n")
    return path


def tiny_data(directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    for index, name in enumerate(bench.SCENE_OF):
        write_walkers(directory / f"{name}.txt", [(index, 0, 1.0, 0.1 * index, 0.05), (0, index, -0.8, 0.5, -0.04),
                                                  (3, 3, 0.6, -0.6, 0.02)], frames=90)
    return directory


def strict_cv(rows: np.ndarray) -> tuple[float, float, int]:
    """CV over every 20 consecutive annotations, straight from the rows (no framework code)."""
    errors = []
    for ped in np.unique(rows[:, 1]):
        track = rows[rows[:, 1] == ped]
        track = track[np.argsort(track[:, 0])]
        for s in range(len(track) - 19):
            if np.all(np.diff(track[s:s + 20, 0]) == 10):
                xy = track[s:s + 20, 2:4]
                pred = xy[7] + (xy[7] - xy[6]) * np.arange(1, 13)[:, None]
                errors.append(np.linalg.norm(pred - xy[8:], axis=1))
    errors = np.array(errors)
    return errors.mean(), errors[:, -1].mean(), len(errors)


def test_cv_equals_the_direct_strict_window_computation(tmp_path):
    from scl_framework.sources.eth_ucy import read_rows

    path = write_walkers(tmp_path / "s.txt", [(0, 0, 1.2, 0.0, 0.1), (5, 5, -0.7, 0.7, -0.08)], frames=32)
    with path.open("a") as stream:  # a third walker with a gap: windows on each side only
        stream.write("".join(f"{10 * k}\t9\t{0.5 * k:.3f}\t{0.01 * k * k:.4f}\n" for k in range(45) if k != 22))
    windows = bench.benchmark_windows(tmp_path, ["s"])
    ade, fde = bench.errors(bench.predicted_positions(registry.create("predictors", "cv"), windows), windows)
    expected_ade, expected_fde, n = strict_cv(read_rows(path))
    assert len(windows) == n == 2 * 13 + 3 + 3
    assert ade.mean() == pytest.approx(expected_ade, rel=1e-5) and fde.mean() == pytest.approx(expected_fde, rel=1e-5)


def test_k1_of_a_deterministic_predictor_is_its_plain_ade(tmp_path):
    windows = bench.benchmark_windows(tiny_data(tmp_path / "d"), ["biwi_hotel"])
    cv = registry.create("predictors", "cv")
    plain = bench.errors(bench.predicted_positions(cv, windows, k=1), windows)
    asked = bench.predicted_positions(cv, windows, k=20)  # deterministic: one prediction whatever K
    assert asked.shape[0] == 1
    np.testing.assert_allclose(bench.errors(asked, windows)[0], plain[0])


def test_cvm_s_samples_rotate_the_cv_prediction_and_best_of_k_helps(tmp_path):
    windows = bench.benchmark_windows(tiny_data(tmp_path / "d"), ["biwi_hotel"])
    model = registry.create("predictors", "cvm-s")
    assert model.stochastic
    one = bench.errors(bench.predicted_positions(model, windows, k=1), windows)
    cv = bench.errors(bench.predicted_positions(registry.create("predictors", "cv"), windows), windows)
    np.testing.assert_allclose(one[0], cv[0])  # K = 1: the unrotated mode, plain CV
    samples = bench.predicted_positions(model, windows, k=20, seed=3)
    assert samples.shape[0] == 20
    speeds = (samples[:, :, 0] - windows.last[None]).norm(dim=-1)  # rotations keep the speed
    torch.testing.assert_close(speeds, speeds[:1].expand_as(speeds), rtol=1e-6, atol=1e-9)
    best = bench.errors(samples, windows)
    assert best[0].mean() < cv[0].mean() and best[1].mean() < cv[1].mean()  # curved walkers: some sample is closer


def test_folds_train_on_other_scenes_and_split_in_time(tmp_path):
    assert bench.FOLDS["univ"] == ("students001", "students003")
    for fold, files in bench.FOLDS.items():
        train = bench.training_files(fold)
        assert not set(files) & set(train) and "crowds_zara03" in train
    assert "uni_examples" not in bench.training_files("univ") and "uni_examples" in bench.training_files("eth")
    data = tiny_data(tmp_path / "d")
    split = bench.split_files(data, ["biwi_hotel"], tmp_path / "split")
    train, val = (np.loadtxt(split / f"biwi_hotel.{p}.txt") for p in ("train", "val"))
    assert train[:, 0].max() < val[:, 0].min() and len(train) + len(val) == 3 * 90
    assert 0.15 < len(val) / (len(train) + len(val)) < 0.25


def test_mean_row_and_intervals():
    rng = np.random.default_rng(0)
    rows, reps = [], []
    for i, fold in enumerate(bench.FOLDS):
        ade = rng.uniform(0.1, 1.0, 50)
        clusters = np.column_stack([np.zeros(50), np.arange(50) // 5])
        row, a, f = bench.summarise("cv", fold, 1, ade, 2 * ade, clusters, seed=i)
        assert row["ade_ci"][0] < row["ade"] < row["ade_ci"][1]
        rows.append(row)
        reps.append((a, f))
    mean = bench.mean_row("cv", 1, rows, reps)
    assert mean["ade"] == pytest.approx(np.mean([r["ade"] for r in rows]))
    assert mean["ade_ci"][0] < mean["ade"] < mean["ade_ci"][1]
    # five independent folds average out: the mean's interval is narrower than a fold's
    assert mean["ade_ci"][1] - mean["ade_ci"][0] < np.mean([r["ade_ci"][1] - r["ade_ci"][0] for r in rows])


def test_cli_cv_and_cvm_s_on_the_shipped_data(tmp_path):
    out = tmp_path / "b"
    assert main(["evaluate", "--protocol", "eth-ucy", "--predictors", "cv,cvm-s", "--samples", "20",
                 "--folds", "hotel", "--out", str(out), "--json", str(tmp_path / "b.json")]) == 0
    result = json.loads((tmp_path / "b.json").read_text())
    assert (result["protocol"], result["obs"], result["pred"], result["dt"]) == ("eth-ucy", 8, 12, 0.4)
    rows = {r["predictor"]: r for r in result["rows"]}
    assert rows["cv"]["samples"] == 1 and rows["cvm-s"]["samples"] == 20
    assert rows["cv"]["n_windows"] == rows["cvm-s"]["n_windows"] == 1197
    assert rows["cv"]["ade"] == pytest.approx(0.32, rel=0.01) and rows["cv"]["fde"] == pytest.approx(0.61, rel=0.01)
    assert rows["cvm-s"]["ade"] < rows["cv"]["ade"] and rows["cvm-s"]["fde"] < rows["cv"]["fde"]
    assert set(rows["cv"]) >= {"predictor", "fold", "samples", "n_windows", "ade", "fde", "ade_ci", "fde_ci"}
    assert "| hotel | 1197 |" in (out / "eth_ucy.md").read_text()


@pytest.mark.slow
def test_learned_predictor_per_fold_with_the_recipe_given_and_resumed(tmp_path):
    data = tiny_data(tmp_path / "d")
    out = tmp_path / "b"
    args = ["evaluate", "--protocol", "eth-ucy", "--predictors", "cv,lstm_grid", "--folds", "eth", "--data", str(data),
            "--epochs", "1", "--train-stride", "4", "--encoder-steps", "1", "--reverse", "--average", "0.999",
            "--option", "social_extras=true", "--threads", "1", "--out", str(out), "--json", str(tmp_path / "b.json"),
            "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"]
    assert main(args) == 0
    result = json.loads((tmp_path / "b.json").read_text())
    recipe = result["recipes"]["lstm_grid"]
    assert recipe["reverse"] is True and recipe["average"] == 0.999 and recipe["options.social_extras"] is True
    assert recipe["epochs"] == 1 and recipe["stride"] == 4
    row = next(r for r in result["rows"] if r["predictor"] == "lstm_grid")
    assert row["best_epoch"] == 1 and math.isfinite(row["ade"]) and (out / "eth-lstm_grid.pt").is_file()
    assert fold_runs(tmp_path / "mlflow.db") == {"eth-ucy eth lstm_grid": "FINISHED"}
    assert main(args + ["--resume"]) == 0  # finished fold: the checkpoint is reused, the same figure
    again = json.loads((tmp_path / "b.json").read_text())
    assert next(r for r in again["rows"] if r["predictor"] == "lstm_grid")["ade"] == pytest.approx(row["ade"])


@pytest.mark.slow
def test_loo_passes_the_recipe_to_its_folds(tmp_path):
    from scl_framework.experiments.loo import FOLDS, VALIDATION

    data = tmp_path / "d"
    data.mkdir()
    for index, scene in enumerate(s for files in FOLDS.values() for s in files + VALIDATION):
        write_walkers(data / f"{scene}.txt", [(index, 0, 1.0, 0.1 * index, 0.03), (0, index, -0.8, 0.5, -0.02)], 40)
    assert main(["evaluate", "--protocol", "loo", "--predictors", "cv,lstm_grid", "--folds", "ETH", "--data", str(data),
                 "--epochs", "1", "--train-stride", "4", "--encoder-steps", "1", "--reverse", "--average", "0.999",
                 "--option", "social_extras=true", "--threads", "1", "--out", str(tmp_path / "loo"),
                 "--json", str(tmp_path / "loo.json"), "--tracking-uri", f"sqlite:///{tmp_path / 'mlflow.db'}"]) == 0
    rows = json.loads((tmp_path / "loo.json").read_text())
    recipe = next(r for r in rows if r["predictor"] == "lstm_grid")["recipe"]
    assert recipe["reverse"] is True and recipe["average"] == 0.999 and recipe["options.social_extras"] is True
    assert next(r for r in rows if r["predictor"] == "cv")["recipe"] is None
    assert fold_runs(tmp_path / "mlflow.db") == {"loo ETH lstm_grid": "FINISHED"}


def fold_runs(db) -> dict[str, str]:
    """Name -> status of the MLflow runs in ``db`` that logged a validation ADE: each pre-trained
    fold is one run of its own, its epochs' metrics in it."""
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{db}")
    runs = client.search_runs([e.experiment_id for e in client.search_experiments()])
    return {r.info.run_name: r.info.status for r in runs if "ade/val" in r.data.metrics}


@pytest.mark.slow
def test_the_continual_learning_loop_runs_with_the_stochastic_predictor(tmp_path, tiny_config, tracking_uri):
    """EWC + coreset with cvm-s: its losses use forward (plain CV), there is nothing to train."""
    assert main(["run", "--predictor", "cvm-s", "--strategy", "ewc+coreset", "--tasks", "synthetic,synthetic",
                 "--config", str(tiny_config), "--tracking-uri", tracking_uri, "--json", str(tmp_path / "r.json")]) == 0
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["forgotten_ade"] == pytest.approx(0.0, abs=1e-9)
    assert result["ade"][-1] == pytest.approx(result["before_ade"], rel=1e-6)


def test_shipped_checkpoints_name_the_folds_they_saw():
    from scl_framework.experiments.eth_ucy_protocol import _shipped_extra

    assert _shipped_extra("lstm_grid", "eth") == {"checkpoint": "shipped", "seen": []}
    assert _shipped_extra("lstm_grid", "univ")["seen"] == ["students001"]
    assert _shipped_extra("attention", "zara2")["seen"] == ["crowds_zara02"]  # validated on
