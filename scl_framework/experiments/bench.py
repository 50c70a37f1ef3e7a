"""``scl bench``: speed ratios measured side by side in one process.

Ratios, not seconds, so that they hold on a noisy shared machine: the two things of
each ratio are measured alternately in the same process, the order flipping every
round (A B, B A, A B, ...) so that warm-up and drifts of the machine favour neither
side. Every ratio comes with ``KEY_spread`` (min, median, max over its repeats; the
ratio itself is the median). Keys follow docs/cli-contract.md; a key whose component
is not installed (or, for ``bf16_step_vs_fp32``, whose hardware is missing) is ``null``.
The figures behind the ratios are under ``"absolute"``, what they were measured on
under ``"machine"``. docs/performance.md says how each key is measured.
"""
from __future__ import annotations

import copy
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import torch
from torch import nn

from scl_framework.core import numerics, registry
from scl_framework.core.errors import UserError
from scl_framework.core.types import TaskInfo
from scl_framework.experiments.bench_bag import bag_read_rows_per_s
from scl_framework.experiments.bench_cell import PAPER_STEPS, paper_cell_parts
from scl_framework.experiments.bench_input_shift import input_shift_window_ms
from scl_framework.experiments.bench_latency import predict_latency_ms
from scl_framework.experiments.bench_simulation import aggregate_realtime_factors, sim_realtime_factors
from scl_framework.learning.factories import build_predictor, build_strategies, plugin_manager
from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.metrics import prediction_loss
from scl_framework.learning.trainer import TrainConfig, Trainer, adam
from scl_framework.pipeline.examples import aggregate_task

TIMED_EXAMPLES = 400
"""Training set of the timed tasks of a strategy comparison (a random subset of the task): a step
costs the same on any training set, and the task boundary after each timed task (EWC's Fisher
on these examples) stays cheap."""


# ---------------------------------------------------------------------------------------------
# measuring


def _rotate(measures: Sequence[Callable[[], float]], repeats: int) -> list[list[float]]:
    """Every measurement of each of ``measures``, ``repeats`` rounds, the order reversed every other
    round (a b c, c b a, a b c, ...): of any two, each goes first in every other round, so warm-up
    and drifts of the machine favour neither."""
    times: list[list[float]] = [[] for _ in measures]
    for round_ in range(repeats):
        order = range(len(measures)) if round_ % 2 == 0 else reversed(range(len(measures)))
        for index in order:
            times[index].append(measures[index]())
    return times


def _alternate(a: Callable[[], float], b: Callable[[], float], repeats: int) -> tuple[list[float], list[float]]:
    """Every measurement of a and of b, taken alternately: a b, b a, a b, ..."""
    ta, tb = _rotate([a, b], repeats)
    return ta, tb


STABLE = 0.05
"""A ratio is stable when every repeat lies within this fraction of the median (``KEY_spread``)."""


def _within(values: Sequence[float], tolerance: float = STABLE) -> bool:
    median = statistics.median(values)
    return max(values) <= (1 + tolerance) * median and min(values) >= (1 - tolerance) * median


def _rotate_until_stable(measures: Sequence[Callable[[], float]], ratios: Callable[[list[list[float]]], list[list[float]]],
                         min_rounds: int, max_rounds: int, budget_s: float) -> tuple[list[list[float]], bool]:
    """:func:`_rotate`'s rounds, continued past ``min_rounds`` until every ratio series that
    ``ratios(times)`` gives is within ±5 % of its median, or ``max_rounds`` / ``budget_s`` seconds
    are spent; returns the times and whether they ended stable."""
    times: list[list[float]] = [[] for _ in measures]
    started = time.perf_counter()
    for round_ in range(max_rounds):
        order = range(len(measures)) if round_ % 2 == 0 else reversed(range(len(measures)))
        for index in order:
            times[index].append(measures[index]())
        if round_ + 1 >= min_rounds:
            if all(_within(series) for series in ratios(times)):
                return times, True
            if time.perf_counter() - started > budget_s:
                break
    return times, False


def _spread(values: Sequence[float]) -> dict[str, float]:
    return {"min": float(min(values)), "median": float(statistics.median(values)), "max": float(max(values))}


def _put_ratio(result: dict[str, Any], key: str, values: Sequence[float]) -> None:
    """``key``: the median of ``values`` (one ratio per repeat), ``key_spread``: min, median, max."""
    result[key] = float(statistics.median(values))
    result[f"{key}_spread"] = _spread(values)


def _pairwise(ta: Sequence[float], tb: Sequence[float]) -> list[float]:
    """a / b for each round (the two were measured one right after the other)."""
    return [x / y for x, y in zip(ta, tb)]


def _timed(fn: Callable[[], Any]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


STEP_CLOCK: Callable[[], float] = time.perf_counter
"""What :class:`_LoopTimer` reads: wall time; :mod:`scl_framework.experiments.bench_cpu` sets this
thread's CPU time instead."""


LWF_EXAMPLE = "lwf-example"
"""``lwf_step_vs_vanilla`` times the third-party example (examples/lwf_strategy) where it is installed,
else the built-in ``lwf``, the same method in the same hooks."""


class _LoopTimer:
    """Wall time of each task's training loop: its first epoch's start to the task boundary.

    This is what a step costs inside an adaptation (the batch drawn from the buffer, the hooks,
    the per-epoch guard included): the step time of every ratio. ``boundary_at`` is when the
    boundary began, so the caller can time the consolidation (the rest of ``adapt``)."""

    def __init__(self) -> None:
        self.loop_s: list[float] = []
        self.boundary_at = 0.0
        self._start: float | None = None

    @hookimpl(trylast=True)
    def scl_before_epoch(self, epoch: int) -> None:
        if epoch == 0:
            self._start = STEP_CLOCK()

    @hookimpl(tryfirst=True)
    def scl_after_task(self) -> None:
        self.boundary_at = STEP_CLOCK()
        if self._start is not None:
            self.loop_s.append(self.boundary_at - self._start)
            self._start = None


class _Side:
    """One side of a step-time comparison: a trainer with ``strategy`` whose timed tasks all
    start from the same state.

    It first learns a task of ``first_steps`` from ``weights`` (the strategy's state: importances,
    a memory; its task boundary is timed as ``consolidation_s``); the model's weights and the
    strategies' state after it are kept, and every :meth:`step_s` restores both and learns the
    second task again, so that repeats measure the same step (EWC keeps one pair per task: without
    the restore each repeat would add one to the penalty)."""

    def __init__(self, model: nn.Module, strategy: str, config: TrainConfig, data, weights: dict,
                 first_steps: int) -> None:
        self.model = model
        self.strategies = build_strategies(strategy, seed=0)
        self.timer = _LoopTimer()
        self.trainer = Trainer(model, plugin_manager([*self.strategies, self.timer]).hook, config,
                               generator=torch.Generator().manual_seed(0))
        model.load_state_dict(weights)
        self.trainer.adapt(TaskInfo(0, "first", 2, steps=first_steps), data)
        self.consolidation_s = STEP_CLOCK() - self.timer.boundary_at
        self.weights = {k: v.detach().clone() for k, v in model.state_dict().items()}
        self.state = [copy.deepcopy(s.state_dict()) if hasattr(s, "state_dict") else None for s in self.strategies]

    def step_s(self, data, steps: int) -> float:
        """Seconds per optimiser step of one timed second task of ``steps`` steps."""
        self.model.load_state_dict(self.weights)
        for strategy, state in zip(self.strategies, self.state):
            if state is not None:
                strategy.load_state_dict(copy.deepcopy(state))
        self.trainer.adapt(TaskInfo(1, "timed", 2, steps=steps), data)
        return self.timer.loop_s[-1] / steps


def _fresh_step_s(model: nn.Module, weights: dict, data, steps: int, config: TrainConfig,
                  precision: str = "fp32") -> float:
    """Seconds per step of a first task learned from ``weights`` with vanilla (a run's first task)."""
    timer = _LoopTimer()
    model.load_state_dict(weights)
    trainer = Trainer(model, plugin_manager([*build_strategies("vanilla"), timer]).hook, config,
                      generator=torch.Generator().manual_seed(0), precision=precision)
    trainer.adapt(TaskInfo(0, "bench", 1, steps=steps), data)
    return timer.loop_s[-1] / steps


def bare_loop(model: torch.nn.Module, data, steps: int, config: TrainConfig, seed: int = 0) -> None:
    """A plain PyTorch loop: the same optimiser steps as the trainer (fused Adam, clipping), nothing else."""
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = adam(params, config)
    generator = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(data), generator=generator)
    for step in range(steps):
        start = (step * config.batch_size) % max(1, len(data) - config.batch_size)
        batch = data[order[start:start + config.batch_size]]
        optimizer.zero_grad(set_to_none=True)
        loss = prediction_loss(model, batch).mean()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        optimizer.step()


def _matmul_flops_per_s(size: int = 1024, repeats: int = 10, rounds: int = 5) -> float:
    """fp32 matrix-multiply FLOP/s: the best of ``rounds`` (the ceiling, not a noisy average)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    best = 0.0
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(repeats):
            a @ b
        best = max(best, 2 * size ** 3 * repeats / (time.perf_counter() - start))
    return best


def _train_flops_per_step(model: torch.nn.Module, data, batch_size: int) -> float:
    """FLOPs of one training step, counted from the shapes the LSTM and Linear layers see
    in a forward pass (multiply-adds of the gate and output projections), times 3 for
    forward + backward. (torch's FlopCounterMode does not count the fused nn.LSTM.)"""
    flops = 0

    def count(module, inputs, _output) -> None:
        nonlocal flops
        positions = inputs[0].shape[:-1].numel()  # batch x time
        if isinstance(module, nn.LSTM):
            flops += 2 * 4 * module.hidden_size * (module.input_size + module.hidden_size) * positions
        else:
            flops += 2 * module.in_features * module.out_features * positions

    handles = [m.register_forward_hook(count) for m in model.modules() if isinstance(m, (nn.LSTM, nn.Linear))]
    try:
        with torch.no_grad():
            model(data[:batch_size].clone())
    finally:
        for handle in handles:
            handle.remove()
    return 3.0 * flops


# ---------------------------------------------------------------------------------------------
# the machine


def _read_lines(path: str) -> list[str]:
    try:
        with open(path) as file:
            return file.readlines()
    except OSError:
        return []


def bf16_supported() -> bool:
    """Whether the CPU computes in bf16 natively (AVX-512 BF16 or AMX BF16 in /proc/cpuinfo)."""
    return numerics.bf16_supported(torch.device("cpu"))[0]


def flush_denormal_state() -> dict[str, bool]:
    """Whether subnormal float32 values are flushed to zero (FTZ/DAZ, ``torch.set_flush_denormal``):
    ``main_thread`` from one multiply in this thread, ``all_threads`` from a multiply large enough
    to be split over torch's intra-op threads (a thread without the flag leaves values non-zero).
    The mode is a per-thread CPU register, so the two can differ."""
    smallest = torch.ones(1, dtype=torch.int32).view(torch.float32)  # 1.4e-45, the smallest subnormal
    main = bool((smallest * 1.0).item() == 0.0)
    many = torch.ones(1 << 21, dtype=torch.int32).view(torch.float32)
    every = bool(torch.count_nonzero(many * 1.0).item() == 0)
    return {"main_thread": main, "all_threads": every}


def machine() -> dict[str, Any]:
    """What the absolute figures were measured on."""
    import platform

    model = next((line.split(":", 1)[1].strip() for line in _read_lines("/proc/cpuinfo")
                  if line.startswith("model name")), platform.processor() or platform.machine())
    flags = numerics.cpu_flags()
    info: dict[str, Any] = {
        "cpu": model, "cores": os.cpu_count(), "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(), "gpu": torch.cuda.is_available(),
        "cpu_capability": _cpu_capability(),
        "avx512": "avx512f" in flags, "bf16": bf16_supported(),
    }
    try:
        info["load_average"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    return info


def _cpu_capability() -> str | None:
    try:
        return torch.backends.cpu.get_cpu_capability()
    except AttributeError:
        return None


# ---------------------------------------------------------------------------------------------
# the setup


def _setup(quick: bool, predictor_name: str | None = None):
    """(name, random-weight model, shipped-checkpoint model or None, the task's examples).

    Both models share the shipped model's frozen feature extractors where there is one, so that
    they train on the same examples; the examples are a real square task (T = 200 s, stride 1)
    or, for --quick, a fifth of its examples (stride 5)."""
    predictor_name = predictor_name or ("lstm_grid" if "lstm_grid" in registry.names("predictors") else "lstm")
    env_name = "square" if "square" in registry.names("environments") else "synthetic"
    shipped = None
    if predictor_name == "lstm_grid":
        try:
            shipped = build_predictor("lstm_grid", {})
        except UserError:  # no shipped checkpoint in this installation: random weights only
            shipped = None
        options = {"checkpoint": None} | ({"encoder": shipped.encoder, **shipped.options} if shipped is not None else {})
        model = build_predictor("lstm_grid", options)
    else:
        model = build_predictor(predictor_name, {})
    env = registry.get("environments", env_name)(seed=0)
    data, _ = aggregate_task(env.frames(200.0), model.feature_extractors(), 0,
                             t_tbptt=15, t_pred=15, stride=5 if quick else 1)
    return predictor_name, model, shipped, data


def _subset(data, size: int, seed: int = 0):
    if len(data) <= size:
        return data
    chosen = torch.randperm(len(data), generator=torch.Generator().manual_seed(seed))[:size]
    return data[chosen.sort().values]


# ---------------------------------------------------------------------------------------------
# the keys


def bf16_step_vs_fp32(model: nn.Module, weights: dict, data, config: TrainConfig, steps: int,
                      repeats: int) -> list[float] | None:
    """Per-round ratios of a training step with the trainer's ``precision="bf16"`` (the forward pass
    and the loss under ``torch.autocast("cpu", bfloat16)``) to the fp32 step, batch
    ``config.batch_size``; None where the CPU has no bf16."""
    if not bf16_supported():
        return None
    for precision in ("fp32", "bf16"):  # both kernels' first use (primitive creation), untimed
        _fresh_step_s(model, weights, data, 2, config, precision)
    bf16, fp32 = _alternate(lambda: _fresh_step_s(model, weights, data, steps, config, "bf16"),
                            lambda: _fresh_step_s(model, weights, data, steps, config, "fp32"), repeats)
    model.load_state_dict(weights)
    return _pairwise(bf16, fp32)


def scl_command() -> list[str]:
    """How to start ``scl``: the installed script next to this interpreter, else ``python -m``."""
    script = Path(sys.executable).with_name("scl")
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "scl_framework.cli.main"]


def cli_start_s(repeats: int) -> list[float]:
    """Wall seconds of ``scl list`` as a subprocess, ``repeats`` times (in an empty directory)."""
    times = []
    with tempfile.TemporaryDirectory(prefix="scl-bench-") as tmp:
        for _ in range(repeats):
            start = time.perf_counter()
            subprocess.run([*scl_command(), "list"], cwd=tmp, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, check=True)
            times.append(time.perf_counter() - start)
    return times


def demo_cold_s(command: Sequence[str] | None = None, timeout: float = 3 * 3600) -> tuple[float | None, str | None]:
    """(wall seconds of ``scl demo`` in a fresh temporary directory, None), or (None, why it failed).

    Cold: its output (``--out``, with the example cache), its MLflow store (``--tracking-uri``)
    and matplotlib's and the XDG caches all start empty in that directory, its working directory.
    ``command``: what to run instead of ``scl demo`` (for tests); ``--out`` and ``--tracking-uri``
    are appended."""
    with tempfile.TemporaryDirectory(prefix="scl-bench-demo-") as tmp:
        env = dict(os.environ, MPLCONFIGDIR=os.path.join(tmp, "mpl"), XDG_CACHE_HOME=os.path.join(tmp, "cache"))
        command = [*(command or [*scl_command(), "demo"]), "--out", os.path.join(tmp, "demo"),
                   "--tracking-uri", f"sqlite:///{os.path.join(tmp, 'mlflow.db')}"]
        start = time.perf_counter()
        try:
            done = subprocess.run(command, cwd=tmp, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return None, f"scl demo did not finish in {timeout:.0f} s"
        elapsed = time.perf_counter() - start
        if done.returncode != 0:
            last = (done.stderr or "").strip().splitlines()[-1:] or [""]
            return None, f"scl demo exited with {done.returncode}: {last[0]}"
        return elapsed, None


class _EvalTimer:
    """Per task: seconds the trainer spends evaluating and the rest of its adaptation, evaluations
    and training steps counted.

    An evaluation during a task runs between the last ``scl_after_batch`` and ``scl_evaluation``;
    the one after the task between the end of ``scl_after_task`` (consolidation) and
    ``scl_evaluation``. The adaptation runs from ``scl_before_task`` to ``scl_task_end``."""

    def __init__(self) -> None:
        self.tasks: list[dict[str, float]] = []
        self._mark = 0.0
        self._task: dict[str, float] = {}

    @hookimpl(tryfirst=True)
    def scl_before_task(self) -> None:
        self._task = {"start": time.perf_counter(), "eval_s": 0.0, "evaluations": 0, "steps": 0}

    @hookimpl(trylast=True)
    def scl_after_batch(self) -> None:
        self._task["steps"] += 1
        self._mark = time.perf_counter()

    @hookimpl(wrapper=True)
    def scl_after_task(self):
        result = yield
        self._mark = time.perf_counter()
        return result

    @hookimpl(tryfirst=True)
    def scl_evaluation(self) -> None:
        if self._task:
            self._task["eval_s"] += time.perf_counter() - self._mark
            self._task["evaluations"] += 1

    @hookimpl(tryfirst=True)
    def scl_task_end(self) -> None:
        task, self._task = self._task, {}
        task["adapt_s"] = time.perf_counter() - task.pop("start")
        task["train_s"] = task["adapt_s"] - task["eval_s"]
        self.tasks.append(task)


PAPER = TrainConfig(steps=250, eval_every=50)


def _evaluations_per_task(config: TrainConfig) -> int:
    """Evaluations of one task's adaptation with validation: every ``eval_every`` steps before the last, and after it."""
    return (len(range(config.eval_every, config.steps, config.eval_every)) if config.eval_every else 0) + 1


def _paper_fractions(tasks: Sequence[dict[str, float]]) -> list[float]:
    """Per task: evaluation / training seconds of the paper's budget (250 steps, an evaluation every
    50 and after the task), from the task's seconds per evaluation and per step."""
    out = []
    for task in tasks:
        per_eval = task["eval_s"] / max(1, task["evaluations"])
        per_step = task["train_s"] / max(1, task["steps"])
        out.append(per_eval * _evaluations_per_task(PAPER) / (per_step * PAPER.steps))
    return out


def eval_fraction_run(predictor: str, seed: int = 0) -> dict[str, Any]:
    """A paper-budget ``scl run`` (3 tasks, 250 steps each, an evaluation every 50, validation sets of
    100) timed by :class:`_EvalTimer` (no other plugins: tracking is not part of it)."""
    from scl_framework.core.config import RunConfig
    from scl_framework.drivers.sequence import run_sequence

    timer = _EvalTimer()
    config = RunConfig.resolve(predictor=predictor, budget="paper", seed=seed, plugins=[])
    outcome = run_sequence(config, extra_plugins=[timer])
    return {"tasks": timer.tasks, "timing": outcome.result.get("timing", {})}


def eval_fraction_quick(model: nn.Module, weights: dict, data, steps: int = 50,
                        eval_every: int = 25) -> list[dict[str, float]]:
    """One task of ``steps`` steps, evaluated every ``eval_every`` and after it, on 3 validation sets of
    100 examples drawn from ``data``: the seconds per evaluation and per step of a paper-budget run."""
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(1))
    validation = {f"task{i}": data[order[100 * i:100 * (i + 1)].sort().values] for i in range(3)}
    timer = _EvalTimer()
    model.load_state_dict(weights)
    trainer = Trainer(model, plugin_manager([*build_strategies("vanilla"), timer]).hook,
                      TrainConfig(steps=steps, eval_every=eval_every), generator=torch.Generator().manual_seed(0))
    trainer.adapt(TaskInfo(0, "bench", 3, steps=steps), data, validation)
    return timer.tasks


def _run_timing_fraction(timing: dict[str, Any]) -> float | None:
    """eval_s / train_s from the run result's ``timing``, where the run records them."""
    if "eval_s" not in timing or "train_s" not in timing:
        return None
    total = lambda v: float(sum(v)) if isinstance(v, (list, tuple)) else float(v)  # noqa: E731
    train = total(timing["train_s"])
    return total(timing["eval_s"]) / train if train > 0 else None


# ---------------------------------------------------------------------------------------------


def run_bench(quick: bool = False, predictor: str | None = None, steps: int | None = None,
              demo: bool | None = None) -> dict[str, Any]:
    """:func:`measure` with subnormals flushed, as every model computes (the flag is put back after,
    so that a caller's own arithmetic, e.g. a test process's, is left as it was)."""
    with numerics.subnormals_flushed():
        return measure(quick, predictor, steps, demo)


@dataclass
class _Bench:
    """What the phases of one :func:`measure` share: the set-up, the budgets and the result they fill."""

    quick: bool
    steps: int
    repeats: int
    rounds: tuple[int, int, float]
    """``_rotate_until_stable``'s min and max rounds and seconds per ratio."""
    predictor: str
    model: nn.Module
    shipped: nn.Module | None
    data: Any
    config: TrainConfig
    result: dict[str, Any]
    initial: dict = field(default_factory=dict)
    shipped_weights: dict | None = None
    vanilla_steps: list[float] = field(default_factory=list)
    unstable: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.absolute: dict[str, Any] = self.result["absolute"]

    def until_stable(self, key: str, measures: Sequence[Callable[[], float]],
                     ratios: Callable[[list[list[float]]], list[list[float]]]) -> list[list[float]]:
        times, stable = _rotate_until_stable(measures, ratios, *self.rounds)
        if not stable:
            self.unstable.append(key)
        return times

    def trainer_run(self, weights: dict) -> float:
        """Seconds per step of the whole adaptation (vanilla, a first task from ``weights``)."""
        self.model.load_state_dict(weights)
        trainer = Trainer(self.model, plugin_manager(build_strategies("vanilla")).hook, self.config,
                          generator=torch.Generator().manual_seed(0))
        return _timed(lambda: trainer.adapt(TaskInfo(0, "bench", 1, steps=self.steps), self.data)) / self.steps

    def bare_run(self) -> float:
        self.model.load_state_dict(self.initial)
        return _timed(lambda: bare_loop(self.model, self.data, self.steps, self.config)) / self.steps


def _trainer_phase(b: _Bench) -> None:
    """The trainer against a bare loop, and (lstm_grid) the shipped checkpoint against random weights:
    a run's first task from each; the trainer's run on random weights is in both ratios."""
    result, absolute = b.result, b.absolute
    b.initial = {k: v.detach().clone() for k, v in b.model.state_dict().items()}
    bare_loop(b.model, b.data, 3, b.config)  # first use of every kernel (oneDNN, allocator, torchrl), untimed
    _fresh_step_s(b.model, b.initial, b.data, 3, b.config)
    measures = [lambda: b.trainer_run(b.initial), b.bare_run]
    if b.shipped is not None:
        b.shipped_weights = {k: v.detach().clone() for k, v in b.shipped.state_dict().items()}
        measures.append(lambda: b.trainer_run(b.shipped_weights))
    trainer_s, bare_s, *shipped_s = b.until_stable("trainer_vs_bare_loop", measures, lambda t: [
        _pairwise(t[0], t[1])] + ([_pairwise(t[2], t[0])] if len(t) > 2 else []))
    _put_ratio(result, "trainer_vs_bare_loop", _pairwise(trainer_s, bare_s))
    absolute |= {"trainer_step_ms": 1e3 * statistics.median(trainer_s),
                 "bare_loop_step_ms": 1e3 * statistics.median(bare_s),
                 "step_ms_random": 1e3 * statistics.median(trainer_s)}
    if b.shipped is not None:
        _put_ratio(result, "shipped_step_vs_random", _pairwise(shipped_s[0], trainer_s))
        absolute |= {"step_ms_shipped": 1e3 * statistics.median(shipped_s[0]),
                     "shipped_subnormal_fraction": _subnormal_fraction(b.shipped_weights)}
    else:
        result["shipped_step_vs_random"] = None
        absolute["step_ms_shipped"] = None


def _strategies_phase(b: _Bench) -> None:
    """Each strategy against vanilla, both on their second task, measured alternately."""
    result, absolute, steps = b.result, b.absolute, b.steps
    timed = _subset(b.data, TIMED_EXAMPLES)
    first_steps = min(5, steps)  # gives a strategy its state; how long the first task trains costs nothing later
    vanilla = _Side(b.model, "vanilla", b.config, b.data, b.initial, first_steps)
    for name in ("ewc", "si", "coreset", "lwf"):
        key = f"{name}_step_vs_vanilla"
        if name not in registry.names("strategies"):
            result[key] = None
            continue
        strategy = LWF_EXAMPLE if name == "lwf" and LWF_EXAMPLE in registry.names("strategies") else name
        side = _Side(b.model, strategy, b.config, b.data, b.initial, first_steps)
        strategy_s, vanilla_s = b.until_stable(key, [lambda: side.step_s(timed, steps), lambda: vanilla.step_s(
            timed, steps)], lambda t: [_pairwise(t[0], t[1])])
        b.vanilla_steps += vanilla_s
        _put_ratio(result, key, _pairwise(strategy_s, vanilla_s))
        absolute[f"{name}_step_ms"] = 1e3 * statistics.median(strategy_s)
        if name == "ewc":
            epochs = [v * len(b.data) / b.config.batch_size for v in vanilla_s]
            _put_ratio(result, "fisher_vs_epoch", [side.consolidation_s / e for e in epochs])
            absolute |= {"fisher_s": side.consolidation_s, "epoch_s": statistics.median(epochs)}
    result.setdefault("fisher_vs_epoch", None)
    if not b.vanilla_steps:
        b.vanilla_steps = [vanilla.step_s(timed, steps) for _ in range(b.repeats)]
    absolute["vanilla_step_ms"] = 1e3 * statistics.median(b.vanilla_steps)


def _adapt_flops_phase(b: _Bench) -> None:
    """One task's adaptation at the default budget against the stream's time, and the training
    step's share of the machine's matrix-product peak."""
    paper_steps, task_length = TrainConfig().steps, 200.0
    if b.quick:  # estimated from the step times
        adapt = [v * paper_steps for v in b.vanilla_steps]
    else:  # measured
        b.model.load_state_dict(b.initial)
        trainer = Trainer(b.model, plugin_manager(build_strategies("vanilla")).hook,
                          TrainConfig(steps=paper_steps, eval_every=0), generator=torch.Generator().manual_seed(0))
        adapt = [_timed(lambda: trainer.adapt(TaskInfo(0, "bench", 1, steps=paper_steps), b.data))]
    _put_ratio(b.result, "adapt_realtime_factor", [a / task_length for a in adapt])
    b.absolute |= {"adapt_s": statistics.median(adapt), "adapt_measured": not b.quick}
    flops = _train_flops_per_step(b.model, b.data, b.config.batch_size)
    peak = _matmul_flops_per_s()
    _put_ratio(b.result, "train_flops_fraction_of_peak", [(flops / v) / peak for v in b.vanilla_steps])
    b.absolute |= {"matmul_gflops": peak / 1e9, "train_gflops": flops / statistics.median(b.vanilla_steps) / 1e9}


def _bf16_phase(b: _Bench) -> None:
    bf16 = bf16_step_vs_fp32(b.model, b.initial, b.data, b.config, steps=max(3, b.steps // 3), repeats=b.repeats + 1)
    if bf16 is None:
        b.result["bf16_step_vs_fp32"] = None
    else:
        _put_ratio(b.result, "bf16_step_vs_fp32", bf16)


def _eval_fraction_phase(b: _Bench) -> None:
    """Evaluation against training time, on the paper's budget."""
    result, absolute = b.result, b.absolute
    if b.quick:  # one task on the paper's schedule, from the model a run starts from
        eval_model, eval_weights = (b.shipped, b.shipped_weights) if b.shipped is not None else (b.model, b.initial)
        tasks = eval_fraction_quick(eval_model, eval_weights, b.data)
        run_fraction = None
    else:
        paper_run = eval_fraction_run(b.predictor)
        tasks = paper_run["tasks"]
        run_fraction = _run_timing_fraction(paper_run["timing"])
        absolute["paper_run_adapt_s"] = paper_run["timing"].get("adapt_s")
    _put_ratio(result, "eval_fraction", _paper_fractions(tasks))  # the spread: over the tasks
    absolute["eval_fraction_bench_timer"] = result["eval_fraction"]
    if run_fraction is not None:  # the run's own timing, where it records evaluation and training time
        result["eval_fraction"] = run_fraction
    absolute["eval_fraction_tasks"] = [{k: (round(v, 4) if isinstance(v, float) else v) for k, v in t.items()}
                                       for t in tasks]
    absolute["eval_fraction_measured"] = ("a paper-budget scl run" if not b.quick else
                                          "one task of 50 steps, 3 validation sets of 100, scaled to the paper's budget")
    b.model.load_state_dict(b.initial)


def _paper_cell_phase(b: _Bench) -> None:
    """One paper-budget cell of the grid, in parts (quick: 25 steps a task, training scaled to 250)."""
    min_rounds, max_rounds, budget_s = b.rounds
    cell = paper_cell_parts(b.predictor, steps=min(b.steps, 25) if b.quick else PAPER_STEPS,
                            min_rounds=min_rounds if b.quick else 2, max_rounds=max_rounds if b.quick else 3,
                            budget_s=budget_s, tolerance=STABLE)
    b.result["paper_cell_non_training_fraction"] = cell["non_training_fraction"]
    b.result["paper_cell_non_training_fraction_spread"] = _spread(cell["non_training_fraction_rounds"])
    if not cell["stable"]:
        b.unstable.append("paper_cell_non_training_fraction")
    b.absolute["paper_cell"] = cell


def _simulation_phase(b: _Bench) -> None:
    factors = {str(n): sim_realtime_factors(n, seconds=50.0 if b.quick else 200.0) for n in (6, 10, 20)}
    b.result["sim_realtime_factor"] = {n: max(f) for n, f in factors.items()}
    b.result["sim_realtime_factor_spread"] = {n: _spread(f) for n, f in factors.items()}


def _aggregation_phase(b: _Bench) -> None:
    seconds = 20.0 if b.quick else 200.0
    aggregate = aggregate_realtime_factors(seconds=seconds, budget_s=10.0 if b.quick else 60.0)
    _put_ratio(b.result, "aggregate_realtime_factor", aggregate)
    b.absolute |= {"aggregate_stream_s": seconds, "aggregate_s": statistics.median(aggregate) * seconds}


def _latency_phase(b: _Bench) -> None:
    b.result["predict_latency_ms"] = predict_latency_ms(quick=b.quick)
    if not b.quick:
        b.absolute["predict_latency_ms_idle"] = predict_latency_ms(adapting=False)


def _bag_read_phase(b: _Bench) -> None:
    _put_ratio(b.result, "bag_read_rows_per_s", bag_read_rows_per_s(20_000 if b.quick else 100_000))


def _input_shift_phase(b: _Bench) -> None:
    _put_ratio(b.result, "input_shift_window_ms", input_shift_window_ms(quick=b.quick)["ms"])
    b.absolute |= {"window_ms": 200.0, "input_shift_window_fraction": b.result["input_shift_window_ms"] / 200.0}


def _cli_start_phase(b: _Bench) -> None:
    starts = cli_start_s(3 if b.quick else 5)
    b.result["cli_start_s"] = float(statistics.median(starts))
    b.result["cli_start_s_spread"] = _spread(starts)
    b.absolute["cli_start_best_s"] = min(starts)


def _avalanche_phase(b: _Bench) -> None:
    from scl_framework.experiments.bench_avalanche import avalanche_phase  # an optional extra: its own module

    avalanche_phase(b, sys.modules[__name__])


def _demo_phase(b: _Bench) -> None:
    b.result["demo_cold_s"], error = demo_cold_s()
    if error:
        b.absolute["demo_error"] = error


PHASES: tuple[tuple[str, Callable[[_Bench], None]], ...] = (
    ("trainer_bare_shipped", _trainer_phase), ("strategies", _strategies_phase), ("adapt_flops", _adapt_flops_phase),
    ("bf16", _bf16_phase), ("eval_fraction", _eval_fraction_phase), ("paper_cell", _paper_cell_phase),
    ("simulation", _simulation_phase), ("aggregation", _aggregation_phase), ("latency", _latency_phase),
    ("bag_read", _bag_read_phase), ("input_shift", _input_shift_phase), ("cli_start", _cli_start_phase),
    ("avalanche", _avalanche_phase), ("demo", _demo_phase))
"""The bench's measurements in order (``absolute.phase_s`` times each); ``demo`` only with ``demo``."""


def measure(quick: bool = False, predictor: str | None = None, steps: int | None = None,
            demo: bool | None = None) -> dict[str, Any]:
    """Every key of docs/cli-contract.md's benchmark result, plus the absolute figures behind the ratios:
    the :data:`PHASES`, each timed.

    ``predictor`` (default: the paper's ``lstm_grid``, random weights) and ``steps`` per measurement
    (default 20 quick, 100 full: enough that one-off setup is amortised as in a task) are for tests;
    ``demo`` (default: the full bench only) whether to time a cold ``scl demo``.
    """
    started = time.perf_counter()
    demo = (not quick) if demo is None else demo
    flush_supported = numerics.flushing()  # run_bench flushes, as every model computes
    predictor_name, model, shipped, data = _setup(quick, predictor)
    steps = steps or (20 if quick else 100)
    result: dict[str, Any] = {"predictor": predictor_name, "examples": len(data), "steps": steps,
                              "machine": machine(), "absolute": {}}
    result["machine"]["flush_denormal"] = flush_denormal_state() | {"supported": flush_supported}
    bench = _Bench(quick, steps, 2 if quick else 3, (3, 10, 40.0) if quick else (3, 12, 240.0), predictor_name,
                   model, shipped, data, TrainConfig(steps=steps, eval_every=0), result)
    phases = bench.absolute["phase_s"] = {"setup": time.perf_counter() - started}
    for name, run in PHASES:
        if name != "demo" or demo:
            began = time.perf_counter()
            run(bench)
            phases[name] = time.perf_counter() - began
    result["unstable"] = bench.unstable
    result["machine"]["load_average_end"] = machine().get("load_average")
    result["bench_s"] = time.perf_counter() - started
    return result


def _subnormal_fraction(weights: dict) -> float:
    """Fraction of the float32 values in ``weights`` that are subnormal (non-zero, below the smallest
    normal), read from their bits: with subnormals flushed (DAZ) a comparison would read them as 0."""
    total = subnormal = 0
    for value in weights.values():
        if value.dtype != torch.float32:
            continue
        bits = value.detach().contiguous().view(torch.int32) & 0x7FFFFFFF
        subnormal += int(((bits > 0) & (bits < 0x00800000)).sum())
        total += value.numel()
    return subnormal / total if total else 0.0
