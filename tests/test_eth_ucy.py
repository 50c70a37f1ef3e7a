"""The ETH/UCY loader (resampling, velocities, gaps, bad rows), CV on straight lines, the CLI."""
import json

import numpy as np
import pytest

from scl_framework.cli.main import main
from scl_framework.core.errors import DataError
from scl_framework.sources.eth_ucy import DATA_DIR, TEST_SCENES, TRAIN_SCENES, load_scene, read_rows
from scl_framework.drivers.pretraining import evaluate_scenes
from scl_framework.predictors.cv import ConstantVelocity


def write(path, rows):
    path.write_text("".join("\t".join(str(v) for v in row) + "\n" for row in rows))
    return path


def test_resampled_to_0_2_s_with_backward_difference_velocities(tmp_path):
    # pedestrian 1: x = 0, 0.4, 1.2 at 0.4 s steps; pedestrian 2 only at frame 10 and 20
    path = write(tmp_path / "s.txt", [(0, 1, 0.0, 0.0), (10, 1, 0.4, 0.0), (10, 2, 5.0, 5.0),
                                      (20, 1, 1.2, 0.0), (20, 2, 5.0, 5.8)])
    frames = load_scene(path)
    assert [f.time for f in frames] == pytest.approx([0.0, 0.2, 0.4, 0.6, 0.8])
    one = np.array([f.positions[f.ids == 1][0, 0] for f in frames])
    assert one == pytest.approx([0.0, 0.2, 0.4, 0.8, 1.2])
    vx = np.array([f.velocities[f.ids == 1][0, 0] for f in frames])
    assert vx == pytest.approx([1.0, 1.0, 1.0, 2.0, 2.0])  # first row takes the second's velocity
    assert frames[0].ids.tolist() == [1] and sorted(frames[2].ids.tolist()) == [1, 2]
    two = [f.velocities[f.ids == 2][0] for f in frames[2:]]
    assert np.allclose(two, [[0, 2], [0, 2], [0, 2]])


def test_gaps_split_tracks_and_single_annotations_vanish(tmp_path):
    path = write(tmp_path / "g.txt", [(0, 1, 0, 0), (10, 1, 0.4, 0), (40, 1, 1.6, 0), (50, 1, 2.0, 0),
                                      (100, 3, 9, 9)])
    frames = load_scene(path)
    present = [f.time for f in frames if 1 in f.ids]
    assert present == pytest.approx([0.0, 0.2, 0.4, 1.6, 1.8, 2.0])  # nothing invented in the gap
    assert all(3 not in f.ids for f in frames)


@pytest.mark.parametrize("line, reason", [("0\t1\t2.0", "expected 4 values"), ("0\t1\tx\t2", "not a number"),
                                          ("0\t1\tnan\t2", "non-finite"), ("0.5\t1\t1\t2", "frame and pedestrian ids must be integers")])
def test_bad_rows_name_file_row_and_reason(tmp_path, line, reason):
    path = tmp_path / "bad.txt"
    path.write_text("0\t1\t0\t0\n\n" + line + "\n")
    with pytest.raises(DataError, match=rf"bad.txt: row 3: {reason}"):
        read_rows(path)


def test_cli_reports_bad_data_and_missing_scenes_in_one_line(tmp_path, capsys):
    (tmp_path / "bad.txt").write_text("0 1 0 0\n10 1 oops 0\n")
    assert main(["evaluate", "--predictor", "cv", "--data", str(tmp_path), "--scenes", "bad"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "bad.txt: row 2: not a number" in err
    assert main(["evaluate", "--predictor", "cv", "--data", str(tmp_path), "--scenes", "nope"]) == 2
    assert "nope.txt" in capsys.readouterr().err


def test_constant_velocity_is_exact_on_straight_lines(straight_scene, tmp_path):
    result, counts = evaluate_scenes(ConstantVelocity(), straight_scene(tmp_path), ["line"], stride=1)
    assert counts["line"] > 0 and result.n == counts["line"]
    assert float(result.ade.max()) < 1e-5 and float(result.fde.max()) < 1e-5


@pytest.fixture(scope="module")
def tracking(tmp_path_factory):
    """One MLflow store for the CLI tests of this module (creating a sqlite store takes seconds)."""
    return ["--tracking-uri", f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"]


@pytest.mark.slow
def test_evaluate_command_writes_the_contract_keys(straight_scene, tmp_path, tracking):
    out = tmp_path / "r.json"
    code = main(["evaluate", "--predictor", "cv", "--data", str(straight_scene(tmp_path)), "--scenes", "line",
                 "--json", str(out), *tracking])
    assert code == 0
    result = json.loads(out.read_text())
    assert {"ade", "fde", "ade_std", "fde_std", "n"} <= set(result) and result["ade"] < 1e-5


@pytest.mark.slow
def test_pretrain_writes_a_checkpoint_that_evaluate_loads(straight_scene, tmp_path, tracking):
    data, ckpt = straight_scene(tmp_path), tmp_path / "m.pt"
    (data / "held_out.txt").write_text((data / "line.txt").read_text())  # a test scene is never trained on
    assert main(["pretrain", "--data", str(data), "--scenes", "line", "--val-scenes", "", "--test-scenes", "held_out",
                 "--epochs", "1", "--stride", "10", "--no-mirror", "--encoder-steps", "1", "--threads", "1",
                 "--out", str(ckpt), "--json", str(tmp_path / "p.json"), *tracking]) == 0
    summary = json.loads((tmp_path / "p.json").read_text())
    assert summary["steps"] == 1 and summary["n_train"] > 0 and summary["mlflow_run_id"]
    out = tmp_path / "e.json"
    assert main(["evaluate", "--predictor", "lstm_grid", "--checkpoint", str(ckpt), "--data", str(data),
                 "--scenes", "held_out", "--json", str(out), *tracking]) == 0
    assert json.loads(out.read_text())["ade"] == pytest.approx(summary["test"]["ade"], abs=1e-4)


def test_shipped_scenes_are_present():
    for scene in TRAIN_SCENES + TEST_SCENES:
        assert (DATA_DIR / f"{scene}.txt").is_file()
    assert (DATA_DIR / "README.md").read_text().count("Pellegrini") == 1
