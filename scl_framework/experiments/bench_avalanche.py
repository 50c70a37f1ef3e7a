"""The Avalanche side by side of ``scl bench``: ``avalanche_<strategy>_step_vs_ours`` (+ ``_spread``), the
step time of Avalanche 0.6's counterpart of one of our strategies over ours, measured alternately in one
process on the same model (the bench's, behind a tensor interface), the same examples, batch and steps.

Avalanche is an optional extra (``pip install -e '.[avalanche]'`` in a venv of its own: it pins torchvision
0.28.0 beside torch 2.13.0, ~2 GB). Without it the keys are absent and ``absolute.avalanche_note`` says
why. ``import torchvision`` 0.28.0 fails beside torch 2.13.0 until the schemas of its operators
``torchvision::nms`` and ``torchvision::qnms`` exist, so they are defined first (torch.library).

Each round, each side learns a first task of 100 examples (5 steps: the strategy's state) from the same
weights and then, timed, the bench's 400 timed examples (20 steps of 20; docs/performance.md). Our side is
the bench's ``_Side``; Avalanche's side is a fresh strategy each round (its state after the first task is
not restored otherwise), timed from its first training epoch's start to its last one's end by a plugin that
also clips the gradient norm as our trainer does. The differences that remain are in docs/performance.md.
"""
from __future__ import annotations

import copy
import importlib.util
import statistics
from typing import Callable

import torch
from tensordict import TensorDict
from torch import nn

from scl_framework.core import schema
from scl_framework.learning.model_tools import velocity_mse

SHARED = {"vanilla": "Naive", "ewc": "EWC", "er": "Replay", "lwf": "LwF", "gem": "GEM", "agem": "AGEM"}
"""Our strategy -> Avalanche's, each with our defaults where Avalanche has the setting (:func:`_strategy`).
Not compared: SI (Avalanche's is a no-op on the CPU: its reference weights are views of the live ones),
DER and DER++ (Avalanche's keep a class-balanced memory of classification logits), coreset (no
counterpart: its memory joins the training set)."""
FIRST_EXAMPLES = 100
_SCHEMAS: list = []  # the torch.library that defines torchvision's operator schemas, kept alive


def import_avalanche() -> str | None:
    """Import Avalanche's strategies: None, or one line saying why they cannot be."""
    if importlib.util.find_spec("avalanche") is None:
        return "avalanche-lib is not installed: the avalanche_* keys need pip install -e '.[avalanche]' (a venv of its own)"
    try:
        for name in ("nms", "qnms"):
            if not hasattr(torch.ops.torchvision, name):
                if not _SCHEMAS:
                    _SCHEMAS.append(torch.library.Library("torchvision", "DEF"))
                _SCHEMAS[0].define(f"{name}(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
        importlib.import_module("avalanche.training.supervised")
    except Exception as error:  # any failure of a third-party import: report it, measure the rest
        return f"avalanche-lib does not import: {type(error).__name__}: {str(error).splitlines()[0][:200]}"
    return None


class _Packed(nn.Module):
    """Our predictor behind the interface Avalanche calls, ``model(x) -> output``: ``x`` [B, T, D] holds the
    ``obs`` inputs of a batch side by side (``shapes``: key -> trailing shape), the output is the
    predicted velocities [B, T, H, 2]."""

    def __init__(self, model: nn.Module, shapes: dict) -> None:
        super().__init__()
        self.model, self.shapes = model, shapes
        self.sizes = [int(torch.Size(shape).numel()) for shape in shapes.values()]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        parts = x.split(self.sizes, -1)
        inputs = {key: part.unflatten(-1, shape) if shape else part.squeeze(-1)
                  for (key, shape), part in zip(self.shapes.items(), parts)}
        return self.model(TensorDict(inputs, batch_size=x.shape[:1])).get(schema.PRED_VEL)


def pack(data) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """(shapes, x [N, T, D], y [N, T, H, 2]) of our examples for :class:`_Packed`."""
    keys = [k for k in data.keys(True, True) if isinstance(k, tuple) and k[0] == schema.OBS]
    shapes = {k: tuple(data.get(k).shape[2:]) for k in keys}
    x = torch.cat([data.get(k).flatten(2) if data.get(k).dim() > 2 else data.get(k).unsqueeze(-1) for k in keys], -1)
    return shapes, x.float(), data.get(schema.TARGET_VEL)


def _loss(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return velocity_mse(output, target).mean()  # L_pred, the loss of our trainer


def _timer_plugin(clip: float, clock: Callable[[], float]):
    """An Avalanche plugin: seconds (``clock``'s: the bench's ``STEP_CLOCK``, as our side's) and iterations of
    the training loop (first epoch's start to the last one's end), and our trainer's gradient-norm clipping
    before each update."""
    from avalanche.core import SupervisedPlugin

    class LoopTimer(SupervisedPlugin):
        def __init__(self) -> None:
            super().__init__()
            self.start, self.loop_s, self.iterations = None, 0.0, 0

        def before_training_exp(self, strategy, **kwargs) -> None:
            self.start, self.iterations = None, 0

        def before_training_epoch(self, strategy, **kwargs) -> None:
            self.start = self.start or clock()

        def after_training_epoch(self, strategy, **kwargs) -> None:
            self.loop_s = clock() - self.start

        def after_training_iteration(self, strategy, **kwargs) -> None:
            self.iterations += 1

        def before_update(self, strategy, **kwargs) -> None:
            torch.nn.utils.clip_grad_norm_(strategy.model.parameters(), clip)

    return LoopTimer()


def _regression_lwf(alpha: float):
    """Avalanche's LwF plugin with its distillation on our loss's scale: its own is a softmax KL over the
    output units of the classes seen, which regression has none of. The teacher's forward pass on every
    batch, the copy at the boundary and the hooks are Avalanche's."""
    from avalanche.training import LearningWithoutForgetting
    from avalanche.training.plugins import LwFPlugin

    class Regression(LearningWithoutForgetting):
        def _distillation_loss(self, out, prev_out, active_units):
            return _loss(out, prev_out)

        def post_adapt(self, agent, exp):
            self.expcount += 1
            self.prev_model = copy.deepcopy(agent.model)
            self.prev_classes_by_task[0] = {0}

    plugin = LwFPlugin(alpha)
    plugin.lwf = Regression(alpha)
    return plugin


def _strategy(name: str, model: nn.Module, config, plugins: list):
    """Avalanche's counterpart of our ``name`` with our defaults (lam, memory sizes, margin), fused Adam
    with our learning rate, batch ``config.batch_size``, one epoch per experience, no evaluator."""
    from avalanche.training import supervised
    from avalanche.training.plugins import EvaluationPlugin

    common = dict(model=model, optimizer=torch.optim.Adam(model.parameters(), lr=config.lr, fused=True),
                  criterion=_loss, train_mb_size=config.batch_size, train_epochs=1, device="cpu",
                  evaluator=EvaluationPlugin(), eval_every=-1)
    if name == "lwf":
        return supervised.Naive(**common, plugins=[*plugins, _regression_lwf(1.0)])
    options = {"vanilla": {}, "ewc": {"ewc_lambda": 1e6, "mode": "separate"}, "er": {"mem_size": 200},
               "gem": {"patterns_per_exp": 20, "memory_strength": 0.5},
               "agem": {"patterns_per_exp": 20, "sample_size": 20}}[name]
    return getattr(supervised, SHARED[name])(**common, **options, plugins=plugins)


class _AvalancheSide:
    """One round of Avalanche's side: a fresh strategy learns the first experience from ``weights``, then
    the timed one; :meth:`step_s` is the timed loop's seconds per iteration."""

    def __init__(self, name: str, model: nn.Module, weights: dict, first, timed, config,
                 clock: Callable[[], Callable[[], float]]) -> None:
        from avalanche.benchmarks.scenarios.dataset_scenario import benchmark_from_datasets
        from avalanche.benchmarks.utils import AvalancheDataset

        shapes, *_ = pack(first)
        self.name, self.model, self.weights, self.config = name, _Packed(model, shapes), weights, config
        self.clock = clock
        datasets = [AvalancheDataset([torch.utils.data.TensorDataset(*pack(d)[1:])]) for d in (first, timed)]
        self.stream = benchmark_from_datasets(train=datasets).streams["train"]

    def step_s(self) -> float:
        self.model.model.load_state_dict(self.weights)
        timer = _timer_plugin(self.config.grad_clip, self.clock())
        strategy = _strategy(self.name, self.model, self.config, [timer])
        first, timed = list(self.stream)
        strategy.train(first)
        strategy.train(timed)
        return timer.loop_s / timer.iterations


def avalanche_phase(b, bench) -> None:
    """``avalanche_<strategy>_step_vs_ours`` for every strategy of :data:`SHARED` that we register, each
    measured as the bench's other step ratios (alternated rounds, until stable), or ``absolute.avalanche_note``.
    ``b``: the bench's ``_Bench``; ``bench``: the module :mod:`scl_framework.experiments.bench` (its sides
    and its clock; passed, not imported, since the bench imports this module)."""
    from scl_framework.core import registry

    why = import_avalanche()
    if why is not None:
        b.absolute["avalanche_note"] = why
        return
    import avalanche

    first, timed = bench._subset(b.data, FIRST_EXAMPLES, seed=1), bench._subset(b.data, bench.TIMED_EXAMPLES)
    steps = len(timed) // b.config.batch_size
    config = b.config
    ours_ms, theirs_ms = {}, {}
    for name in [n for n in SHARED if n in registry.names("strategies")]:
        key = f"avalanche_{name}_step_vs_ours"
        theirs = _AvalancheSide(name, b.model, b.initial, first, timed, config, lambda: bench.STEP_CLOCK)
        ours = bench._Side(b.model, name, config, first, b.initial, FIRST_EXAMPLES // config.batch_size)
        measures: list[Callable[[], float]] = [theirs.step_s, lambda: ours.step_s(timed, steps)]
        theirs_s, ours_s = b.until_stable(key, measures, lambda t: [bench._pairwise(t[0], t[1])])
        bench._put_ratio(b.result, key, bench._pairwise(theirs_s, ours_s))
        theirs_ms[name], ours_ms[name] = 1e3 * statistics.median(theirs_s), 1e3 * statistics.median(ours_s)
    b.model.load_state_dict(b.initial)
    b.absolute["avalanche"] = {"version": avalanche.__version__, "step_ms": theirs_ms, "ours_step_ms": ours_ms,
                               "strategies": {n: SHARED[n] for n in theirs_ms}, "steps": steps,
                               "first_examples": FIRST_EXAMPLES}


