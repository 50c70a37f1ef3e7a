"""Progress a person can see: bars in a terminal, one flushed line per task / cell in a log."""
from __future__ import annotations

import io
import re

import pytest
import torch

from scl_framework.core.config import RunConfig
from scl_framework.core.types import EvalResult, TaskInfo
from scl_framework.experiments.grid import Cell
from scl_framework.experiments.progress import GridProgress
from scl_framework.plugins.progress import ProgressBars, duration, time_left


class Log(io.StringIO):
    """A non-interactive stream (a log file) that counts its flushes."""

    def __init__(self, tty: bool = False) -> None:
        super().__init__()
        self.tty, self.flushes = tty, 0

    def isatty(self) -> bool:
        return self.tty

    def flush(self) -> None:
        self.flushes += 1
        super().flush()


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def result(ade: float) -> EvalResult:
    return EvalResult(torch.full((4,), ade), torch.full((4,), 2 * ade))


def learn(plugin: ProgressBars, clock: Clock, task: TaskInfo, seconds: float, ade: float) -> None:
    """The hooks of one task, as the trainer calls them, taking ``seconds``."""
    plugin.scl_before_task(task=task)
    for step in range(task.steps):
        plugin.scl_after_batch(step=step + 1, losses={"task": 0.5, "penalty": 0.0})
    clock.now += seconds
    plugin.scl_after_task()
    plugin.scl_task_end(task=task, results={task.name: result(ade), "other": result(9.0)})


def test_durations_read_as_a_person_writes_them():
    assert duration(4.4) == "4 s" and duration(59.4) == "59 s" and duration(190) == "3 min 10 s"
    assert duration(38 * 60 + 20, coarse=True) == "38 min" and duration(9 * 60 + 5, coarse=True) == "9 min 5 s"
    assert duration(3725) == "1 h 02 min"
    assert time_left(25, 100, 150) == "~12 s left" and time_left(10, 0, 5) == "time left unknown"


def test_in_a_log_each_finished_task_is_one_flushed_line_with_elapsed_and_time_left():
    log, clock = Log(), Clock()
    plugin = ProgressBars(stream=log, clock=clock)
    plugin.scl_run_start()
    clock.now += 1.0  # building the validation sets
    learn(plugin, clock, TaskInfo(0, "square", n_tasks=3, steps=50), 12.34, 0.41)
    assert plugin._bar is None  # no bars off a terminal
    lines = log.getvalue().splitlines()
    assert lines == ["task 1/3 square done: 50 steps in 12.3 s, ADE on it 0.41 m; elapsed 13 s, ~27 s left"]
    assert log.flushes == 1
    learn(plugin, clock, TaskInfo(1, "obstacle", n_tasks=3, steps=50), 12.0, 0.5)
    learn(plugin, clock, TaskInfo(2, "hall", n_tasks=3, steps=50), 12.0, 0.6)
    lines = log.getvalue().splitlines()
    assert lines[1] == "task 2/3 obstacle done: 50 steps in 12.0 s, ADE on it 0.50 m; elapsed 25 s, ~13 s left"
    assert lines[2].endswith("elapsed 37 s, ~0 s left") and log.flushes == 3
    assert "\r" not in log.getvalue()


def test_a_task_that_trains_nothing_counts_tasks_and_a_run_without_validation_has_no_error():
    log, clock = Log(), Clock()
    plugin = ProgressBars(stream=log, clock=clock)
    task = TaskInfo(0, "t0", n_tasks=4, steps=0)
    plugin.scl_before_task(task=task)
    clock.now += 2.0
    plugin.scl_task_end(task=task, results={})
    assert log.getvalue() == "task 1/4 t0 done: no training, 2.0 s; elapsed 2 s, ~6 s left\n"


def test_in_a_terminal_bars_are_drawn_and_the_line_is_written_above_them(monkeypatch):
    import tqdm.auto

    made = []
    real = tqdm.auto.tqdm

    class Bar(real):
        def __init__(self, *args, **kwargs):
            made.append(kwargs)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(tqdm.auto, "tqdm", Bar)
    terminal, clock = Log(tty=True), Clock()
    plugin = ProgressBars(stream=terminal, clock=clock)
    task = TaskInfo(0, "square", n_tasks=2, steps=5)
    plugin.scl_before_task(task=task)
    assert plugin._bar is not None and made[0]["total"] == 5 and made[0]["file"] is terminal
    for step in range(1, 6):
        plugin.scl_after_batch(step=step, losses={"task": 0.1, "penalty": 0.0})
    assert plugin._bar.n == 5
    plugin.scl_after_task()
    plugin.scl_task_end(task=task, results={"square": result(0.3)})
    out = terminal.getvalue()
    assert "\r" in out  # a bar was drawn
    assert "task 1/2 square done: 5 steps in 0.0 s, ADE on it 0.30 m; elapsed 0 s, ~0 s left" in out


def test_a_sequence_logs_one_line_per_task_to_stderr_when_it_is_no_terminal(capsys, tmp_path):
    from scl_framework.drivers.sequence import run_sequence

    config = RunConfig.resolve(None, predictor="lstm", strategy="vanilla", tasks=["synthetic", "synthetic"],
                               task_length=16.0, val_size=8, stride=5, plugins=["progress"],
                               train={"steps": 4, "batch_size": 8, "eval_every": 2})
    run_sequence(config)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("task ")]
    assert len(lines) == 2, err
    pattern = (r"task {}/2 {} done: 4 steps in \d+\.\d s, ADE on it \d+\.\d\d m; elapsed \d+ s, "
               r"~\d+ s left")
    assert re.fullmatch(pattern.format(1, "synthetic"), lines[0]), lines[0]
    assert re.fullmatch(pattern.format(2, "synthetic-2"), lines[1]), lines[1]
    assert lines[1].endswith("~0 s left") and "\r" not in err


def test_a_caller_that_draws_its_own_progress_silences_the_bars(capsys):
    from scl_framework.drivers.sequence import run_sequence

    config = RunConfig.resolve(None, predictor="lstm", strategy="vanilla", tasks=["synthetic"], task_length=16.0,
                               val_size=8, stride=5, plugins=["progress"], train={"steps": 2, "eval_every": 0})
    run_sequence(config, plugin_options={"own_progress": True})  # as a reproduction's cells and pre-training
    assert "task 1/1" not in capsys.readouterr().err
    run_sequence(config)
    assert "task 1/1 synthetic done" in capsys.readouterr().err


# --- a reproduction: one line per cell --------------------------------------------------------------

CELLS = [Cell(("square", "obstacle", "hall"), method, 0) for method in ("scl", "vanilla")] + [
    Cell(("square", "obstacle", "hall"), "cv", 0)]


def test_in_a_log_each_finished_cell_is_one_flushed_line_with_elapsed_and_time_left():
    log, clock = Log(), Clock()
    progress = GridProgress(CELLS, [150, 150, 0], stream=log, clock=clock)
    assert progress.overall is None and not progress.bars  # no bars off a terminal
    for _ in range(30):
        progress.advance(0, 5)
    clock.now += 41.0
    progress.finish(0)
    assert log.getvalue() == "cell 1/3 done (scl s0 square-obstacle-hall, 41 s); elapsed 41 s, ~41 s left\n"
    assert log.flushes == 1
    progress.advance(1, 75)
    clock.now += 149.0
    progress.advance(1, 75)
    progress.finish(1, wall_s=150.0)  # the backend's own time of the cell wins
    clock.now += 10.0
    progress.finish(2)  # trains nothing: the cells' count is the work left
    progress.close()
    lines = log.getvalue().splitlines()
    assert lines[1] == "cell 2/3 done (vanilla s0 square-obstacle-hall, 2 min 30 s); elapsed 3 min 10 s, ~1 min 35 s left"
    assert lines[2] == "cell 3/3 done (cv s0 square-obstacle-hall, 10 s); elapsed 3 min 20 s, ~0 s left"
    assert log.flushes == 3 and "\r" not in log.getvalue()
    progress = GridProgress(CELLS[:1], [0], stream=log, clock=clock)
    clock.now += 0.42
    progress.finish(0)
    assert log.getvalue().endswith("cell 1/1 done (scl s0 square-obstacle-hall, 0.4 s); elapsed 0 s, ~0 s left\n")


def test_a_cells_time_starts_after_the_last_cell_that_finished_before_its_first_message():
    log, clock = Log(), Clock()
    progress = GridProgress(CELLS, [10, 10, 10], stream=log, clock=clock)
    progress.advance(0, 5)
    progress.advance(1, 5)  # two workers: both started at the beginning
    clock.now += 20.0
    progress.advance(0, 5)
    progress.finish(0)
    clock.now += 5.0
    progress.advance(2, 5)  # started when cell 0 finished
    clock.now += 5.0
    progress.advance(1, 5)
    progress.finish(1)
    clock.now += 10.0
    progress.advance(2, 5)
    progress.finish(2)
    walls = [re.search(r", ([\d.]+) s\)", line).group(1) for line in log.getvalue().splitlines()]
    assert walls == ["20", "30", "20"]


def test_in_a_terminal_a_reproduction_draws_bars(monkeypatch):
    import sys

    terminal = Log(tty=True)
    monkeypatch.setattr(sys, "stderr", terminal)
    progress = GridProgress(CELLS, [10, 10, 0])
    assert progress.bars and progress.overall is not None
    progress.advance(0, 10)
    assert progress._bars[0].n == 10
    progress.finish(0)
    progress.close()
    out = terminal.getvalue()
    assert "reproduction" in out and "\r" in out and "cell 1/3 done (scl s0 square-obstacle-hall" in out


def test_a_quiet_reproduction_shows_nothing():
    log = Log(tty=True)
    progress = GridProgress(CELLS, [10, 10, 0], disable=True, stream=log)
    progress.advance(0, 10)
    progress.finish(0)
    progress.close()
    assert log.getvalue() == "" and progress.overall is None


@pytest.mark.parametrize("tty", [False, True])
def test_the_progress_plugin_imports_tqdm_only_to_draw(tty):
    import subprocess
    import sys

    code = ("import io, sys\n"
            "from scl_framework.plugins.progress import ProgressBars\n"
            "from scl_framework.experiments import progress\n"
            "assert 'tqdm' not in sys.modules\n"
            f"class S(io.StringIO):\n    def isatty(self): return {tty}\n"
            "from types import SimpleNamespace as Task\n"
            "ProgressBars(stream=S()).scl_before_task(task=Task(index=0, name='a', n_tasks=1, steps=3))\n"
            "print('tqdm' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(tty)
