"""--device and --precision: accepted by every command that trains or evaluates, carried to where the
model computes, one-line errors where the machine lacks them, bf16 close to fp32 where it has them."""
from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from scl_framework.cli.main import main
from scl_framework.core import numerics, schema
from scl_framework.core.config import TrainConfig
from scl_framework.core.types import TaskInfo
from scl_framework.features.grid import GRID
from scl_framework.features.social import SOCIAL
from scl_framework.learning.factories import plugin_manager
from scl_framework.learning.metrics import evaluate
from scl_framework.learning.trainer import Trainer

BF16_HERE, WHY_NOT = numerics.bf16_supported(torch.device("cpu"))


def scene(directory):
    rows = [(10 * k, ped, x0 + 0.4 * k * vx, y0 + 0.4 * k * vy)
            for ped, (x0, y0, vx, vy) in enumerate([(0, 0, 1.2, 0.0), (10, -5, -0.3, 0.9)]) for k in range(40)]
    (directory / "line.txt").write_text("".join("\t".join(map(str, row)) + "\n" for row in rows))
    return directory


def tracks(directory):
    path = directory / "t.csv"
    path.write_text("time,id,x,y,vx,vy\n" + "".join(f"{0.2 * k:.1f},1,{0.2 * k:.2f},0,1,0\n" for k in range(200)))
    return path


def command_lines(tmp_path) -> dict[str, list[str]]:
    return {
        "run": ["run", "--predictor", "lstm", "--tasks", "synthetic"],
        "stream": ["stream", "--tracks", str(tracks(tmp_path))],
        "reproduce": ["reproduce", "--quick", "--out", str(tmp_path / "r")],
        "demo": ["demo", "--out", str(tmp_path / "d")],
        "pretrain": ["pretrain", "--epochs", "0", "--out", str(tmp_path / "m.pt"), "--data", str(scene(tmp_path)),
                     "--scenes", "line", "--val-scenes", "", "--test-scenes", ""],
        "evaluate": ["evaluate", "--predictor", "cv", "--data", str(scene(tmp_path)), "--scenes", "line"],
    }


class Reached(Exception):
    pass


@pytest.mark.parametrize("command", ["run", "stream", "reproduce", "demo", "pretrain", "evaluate"])
def test_every_command_hands_device_and_precision_to_its_code(command, tmp_path, monkeypatch):
    """The flags parse and arrive where the command checks and uses them (a fake GPU and bf16 CPU:
    nothing computes, the check is replaced by a recorder)."""
    seen = []

    def prepare(device, precision):
        seen.append((device, precision))
        raise Reached

    monkeypatch.setattr(numerics, "prepare", prepare)
    with pytest.raises(Reached):
        main(command_lines(tmp_path)[command] + ["--device", "cuda:1", "--precision", "bf16"])
    assert seen == [("cuda:1", "bf16")]


def test_run_and_stream_put_them_into_the_run_config(tmp_path, monkeypatch):
    import scl_framework.drivers.sequence as sequence

    configs = []

    def run_sequence(config, *args, **kwargs):
        configs.append(config)
        raise Reached

    monkeypatch.setattr(sequence, "run_sequence", run_sequence)
    monkeypatch.setattr(numerics, "cpu_flags", lambda: {"amx_bf16"})  # a bf16 CPU, whatever this one is
    lines = command_lines(tmp_path)
    for command in ("run", "stream"):
        with pytest.raises(Reached):
            main(lines[command] + ["--device", "cpu", "--precision", "bf16"])
    assert [(c.device, c.precision) for c in configs] == [("cpu", "bf16"), ("cpu", "bf16")]
    assert "precision" in configs[0].flat() and configs[0].flat()["device"] == "cpu"


def test_the_reproduction_carries_them_into_every_cell(tmp_path, monkeypatch):
    import scl_framework.experiments.reproduce as reproduce
    from scl_framework.cli.commands.reproduce import job_from_args
    from scl_framework.cli.main import build_parser
    from scl_framework.experiments.cell import CellSpec, cell_config
    from scl_framework.experiments.grid import build_cells

    args = build_parser().parse_args(["demo", "--device", "cuda:1", "--precision", "bf16"])
    job = job_from_args(args)
    assert (job.device, job.precision) == ("cuda:1", "bf16")
    specs = []

    def run_cells(cells, spec, *args, **kwargs):
        specs.append(spec)
        raise Reached

    monkeypatch.setattr(reproduce, "run_cells", run_cells)
    monkeypatch.setattr(numerics, "prepare", lambda device, precision: (torch.device("cpu"), precision))
    job.out, job.plugins, job.plugin_options = tmp_path / "r", None, {"tracking_uri": f"file://{tmp_path / 'mlruns'}"}
    job.methods, job.orders, job.seeds, job.progress = ["vanilla"], [("synthetic",)], 1, False
    with pytest.raises(Reached):
        reproduce.reproduce(job)
    cell = build_cells([("synthetic",)], ["vanilla"], 1, None)[0]
    config = cell_config(cell, specs[0])
    assert (config.device, config.precision) == ("cuda:1", "bf16")
    assert (cell_config(cell, CellSpec("lstm", {})).device, cell_config(cell, CellSpec("lstm", {})).precision) \
        == ("cpu", "fp32")


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
@pytest.mark.parametrize("command", ["run", "stream", "reproduce", "demo", "pretrain", "evaluate"])
def test_a_device_this_machine_lacks_is_a_one_line_error(command, tmp_path, capsys):
    assert main(command_lines(tmp_path)[command] + ["--device", "cuda"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"scl {command}: error: device 'cuda' is not available") and "\n" not in err


@pytest.mark.parametrize("command", ["run", "stream", "reproduce", "demo", "pretrain", "evaluate"])
def test_bf16_on_a_cpu_without_it_is_a_one_line_error(command, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(numerics, "cpu_flags", lambda: {"sse2", "avx2"})  # an AVX2 CPU
    assert main(command_lines(tmp_path)[command] + ["--precision", "bf16"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"scl {command}: error: --precision bf16 is not supported on cpu") and "\n" not in err


def lstm_grid_examples(n: int = 64, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({schema.OBS_VEL: torch.randn(n, 15, 2, generator=g),
                       GRID: torch.randn(n, 15, 64, generator=g),
                       SOCIAL: torch.randn(n, 15, 5, 4, generator=g) * 0.5,
                       schema.TARGET_VEL: torch.randn(n, 15, 15, 2, generator=g) * 0.3}, batch_size=[n])


@pytest.mark.skipif(not BF16_HERE, reason=f"no native bf16 here: {WHY_NOT}")
def test_bf16_evaluation_and_training_are_close_to_fp32():
    from scl_framework.predictors.lstm_grid import LSTMGrid

    examples = lstm_grid_examples()
    model = LSTMGrid()  # the shipped checkpoint
    fp32, bf16 = evaluate(model, examples), evaluate(model, examples, precision="bf16")
    assert bf16.ade.dtype == torch.float32
    assert float(bf16.ade.mean()) == pytest.approx(float(fp32.ade.mean()), rel=0.02)
    assert float(bf16.fde.mean()) == pytest.approx(float(fp32.fde.mean()), rel=0.02)

    losses = {}
    for precision in ("fp32", "bf16"):
        model = LSTMGrid()
        trainer = Trainer(model, plugin_manager([]).hook, TrainConfig(steps=3, batch_size=16, eval_every=0),
                          generator=torch.Generator().manual_seed(0), precision=precision)
        trainer.adapt(TaskInfo(0, "t", 1, steps=3), examples)
        assert trainer.step == 3 and trainer.skipped_steps == 0
        losses[precision] = float(evaluate(model, examples).ade.mean())
        assert all(p.dtype == torch.float32 for p in model.parameters())  # autocast: fp32 parameters
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.05)


@pytest.mark.slow
@pytest.mark.skipif(not BF16_HERE, reason=f"no native bf16 here: {WHY_NOT}")
def test_scl_run_in_bf16_is_close_to_fp32(tmp_path, tiny_config, tracking_uri):
    results = {}
    for precision in ("fp32", "bf16"):
        out = tmp_path / f"{precision}.json"
        assert main(["run", "--predictor", "lstm", "--tasks", "synthetic", "--config", str(tiny_config),
                     "--device", "cpu", "--precision", precision, "--json", str(out),
                     "--tracking-uri", tracking_uri]) == 0
        results[precision] = json.loads(out.read_text())
    assert results["bf16"]["seq_end_ade"] == pytest.approx(results["fp32"]["seq_end_ade"], rel=0.05)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
def test_a_run_on_cuda(tmp_path, tiny_config, tracking_uri):
    out = tmp_path / "r.json"
    assert main(["run", "--predictor", "lstm", "--tasks", "synthetic", "--config", str(tiny_config),
                 "--device", "cuda", "--json", str(out), "--tracking-uri", tracking_uri]) == 0
    assert json.loads(out.read_text())["seq_end_ade"] > 0
