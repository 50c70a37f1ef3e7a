"""`scl reproduce --tasks-file`: a study of recorded files gives the rows of the same study simulated,
where the data is identical; bad study files are one-line errors naming the file and the key."""
from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest

from scl_framework.cli.main import build_parser, main
from scl_framework.core.errors import UserError
from scl_framework.experiments.reproduce import reproduce
from scl_framework.experiments.study import load_study
from scl_framework.sources.tasks import stream_seed


ENVS = ("square", "synthetic")
NAMES = {"time": "Time", "id": "PedestrianId", "x": "X", "y": "Y", "vx": "Vx", "vy": "Vy"}


def to_ms_with_other_names(source: Path, target: Path) -> None:
    """A tracker's layout: other column names, an extra column, millisecond stamps."""
    with source.open(newline="") as inp, target.open("w", newline="") as out:
        reader, writer = csv.DictReader(inp), csv.writer(out)
        writer.writerow(["Quality", *NAMES.values()])
        for row in reader:
            writer.writerow(["1", round(float(row["time"]) * 1000), row["id"], row["x"], row["y"], row["vx"], row["vy"]])


def simulate(tmp_path: Path, task_length: float) -> None:
    """The train and validation streams that `scl reproduce` simulates for seed 0, through `scl simulate`."""
    for env in ENVS:
        for split in ("train", "val"):
            folder = tmp_path / "rec" / f"{env}_{split}"
            assert main(["simulate", "--env", env, "--duration", str(task_length),
                         "--seed", str(stream_seed(env, 0, 0, split)), "--out", str(folder)]) == 0
            to_ms_with_other_names(folder / "tracks.csv", tmp_path / "rec" / f"{env}_{split}.csv")


def write_study(path: Path, recorded: bool) -> None:
    lines = []
    for env in ENVS:
        lines.append(f"[environments.{env}]")
        if recorded:
            columns = ", ".join(f'{k} = "{v}"' for k, v in NAMES.items())
            lines += [f'tracks = ["rec/{env}_train.csv"]', f'validation = ["rec/{env}_val.csv"]',
                      f'map = "rec/{env}_train/map.yaml"', f"columns = {{ {columns} }}", 'time_unit = "ms"',
                      "val_stride = 6.0  # non-overlapping 6 s windows, as simulated validation sets are"]
        else:
            lines.append(f'env = "{env}"')
    lines += ["[study]", 'orders = ["square,synthetic"]']
    path.write_text("\n".join(lines) + "\n")


def run_study(tmp_path: Path, name: str, tracking: str, run_options: dict) -> dict:
    args = build_parser().parse_args(["reproduce", "--tasks-file", str(tmp_path / f"{name}.toml"), "--quick",
                                      "--methods", "cv,vanilla", "--seeds", "1", "--predictor", "lstm",
                                      "--out", str(tmp_path / name), "--tracking-uri", tracking])
    from scl_framework.cli.commands.reproduce import job_from_args

    run_options = {**run_options, "val_size": 100}  # every non-overlapping window kept: no draw, as recorded
    job = dataclasses.replace(job_from_args(args), run_options=run_options, workers=1, progress=False)
    return reproduce(job)


@pytest.mark.slow
def test_recorded_study_gives_the_rows_of_the_simulated_study_on_identical_data(tmp_path, tracking_uri, tiny_run):
    simulate(tmp_path, tiny_run["task_length"])
    write_study(tmp_path / "simulated.toml", recorded=False)
    write_study(tmp_path / "recorded.toml", recorded=True)
    simulated = run_study(tmp_path, "simulated", tracking_uri, tiny_run)
    recorded = run_study(tmp_path, "recorded", tracking_uri, tiny_run)
    assert [(r["order"], r["method"]) for r in recorded["rows"]] == [(r["order"], r["method"]) for r in simulated["rows"]]
    for ours, theirs in zip(recorded["rows"], simulated["rows"]):
        for key, value in theirs.items():
            if key.startswith(("forgotten_", "seq_end_")):
                assert ours[key] == pytest.approx(value, abs=1e-4), key
    assert [c["n_val"] for c in recorded["cells"]] == [c["n_val"] for c in simulated["cells"]]
    assert all(min(c["n_val"]) > 0 and min(c["n_train"]) > 0 for c in recorded["cells"])
    vanilla = next(r for r in recorded["rows"] if r["method"] == "vanilla")
    assert vanilla["seq_end_ade"] > 0 and vanilla["forgotten_ade"] != 0  # it learned: not a vacuous match
    for name in ("table.md", "table.tex", "significance.md", "square_curve.png", "reproduction.json"):
        assert (tmp_path / "recorded" / name).is_file()
    assert "[" in (tmp_path / "recorded" / "table.md").read_text()  # mean [low, high]


def bad(tmp_path: Path, text: str) -> str:
    path = tmp_path / "study.toml"
    path.write_text(text)
    with pytest.raises(UserError) as error:
        load_study(path)
    message = str(error.value)
    assert "\n" not in message and message.startswith(str(path))
    return message


def test_bad_study_files_name_the_file_and_the_key(tmp_path):
    (tmp_path / "a.csv").write_text("time,id,x,y\n" + "".join(f"{k * 0.2:.1f},1,{k * 0.2:.2f},0\n" for k in range(200)))
    assert "not valid TOML" in bad(tmp_path, "[environments.a\n")
    assert "environments:" in bad(tmp_path, "[study]\norders = []\n")
    assert "environments.a: give either env" in bad(tmp_path, '[environments.a]\nagents = 3\n')
    assert "environments.a.env: unknown" in bad(tmp_path, '[environments.a]\nenv = "nowhere"\n')
    assert "environments.a.tracks: file not found" in bad(tmp_path, '[environments.a]\ntracks = ["b.csv"]\n')
    assert "environments.a.colour: unknown key" in bad(tmp_path, '[environments.a]\ntracks = "a.csv"\ncolour = 1\n')
    assert "environments.a.time_unit" in bad(tmp_path, '[environments.a]\ntracks = "a.csv"\ntime_unit = "h"\n')
    assert "environments.a.columns: unknown field 'when'" in bad(
        tmp_path, '[environments.a]\ntracks = "a.csv"\ncolumns = { when = "t" }\n')
    assert "environments.a: " in bad(tmp_path, '[environments.a]\ntracks = "a.csv"\ncolumns = { time = "t" }\n')
    assert "study.orders: 'b'" in bad(tmp_path, '[environments.a]\ntracks = "a.csv"\n[study]\norders = ["a,b"]\n')
    assert "environments.a: environment 'square' refuses" in bad(tmp_path, '[environments.a]\nenv = "square"\nwings = 2\n')
    study = load_study(_write(tmp_path / "sub" / "s.toml", '[environments.a]\ntracks = "../a.csv"\n'))
    assert study.environments["a"].tracks == (str((tmp_path / "a.csv").resolve()),)  # relative to the file


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_a_recording_too_short_to_validate_on_is_refused(tmp_path):
    rows = "".join(f"{k * 0.2:.1f},1,{k * 0.2:.2f},0\n" for k in range(100))  # 20 s: 4 s held out
    (tmp_path / "short.csv").write_text("time,id,x,y\n" + rows)
    assert "shorter than one 6 s example" in bad(tmp_path, '[environments.a]\ntracks = "short.csv"\n')
    assert load_study(_write(tmp_path / "ok.toml", '[environments.a]\ntracks = "short.csv"\nval_fraction = 0.5\n'))
