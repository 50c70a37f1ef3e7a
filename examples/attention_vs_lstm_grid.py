"""attention vs lstm_grid side by side, one torch thread: step time (batch 20) and a learning sanity.

    .venv/bin/python examples/attention_vs_lstm_grid.py [STEPS=300] > figures.json

Both models fresh, with one random frozen grid encoder (so the same examples), on the simulated
square: 200 s of seed 0 to train on (stride 1), 60 s of seed 1 to validate on (stride 5). Prints
the JSON behind the table in docs/predictors.md (parameters, step times, losses, ADE/FDE vs CV).
"""
import json
import statistics
import sys
import time

import torch
from scl_framework.core.types import TaskInfo
from scl_framework.core.config import TrainConfig
from scl_framework.features.grid_encoder import GridEncoder
from scl_framework.learning.plugin_set import PluginSet
from scl_framework.learning.metrics import evaluate, prediction_loss
from scl_framework.learning.trainer import Trainer
from scl_framework.pipeline.examples import aggregate_task
from scl_framework.predictors.attention import AttentionOptions, AttentionPredictor
from scl_framework.predictors.cv import ConstantVelocity
from scl_framework.predictors.lstm_grid import LSTMGrid
from scl_framework.sources.environment import build_environment

torch.set_num_threads(1)
STEPS = int(sys.argv[1]) if len(sys.argv) > 1 else 300
torch.manual_seed(0)
encoder = GridEncoder()  # one random frozen encoder for both: the same examples
models = {"attention": lambda: AttentionPredictor(AttentionOptions(None, encoder=encoder)),
          "lstm_grid": lambda: LSTMGrid(None, encoder=encoder)}
extractors = models["attention"]().feature_extractors()
t0 = time.perf_counter()
train, _ = aggregate_task(build_environment("square", seed=0).frames(200.0), extractors, 0, 15, 15, 1)
val, _ = aggregate_task(build_environment("square", seed=1).frames(60.0), extractors, 0, 15, 15, 5)
print(f"examples: train {len(train)}, val {len(val)} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
out = {"threads": torch.get_num_threads(), "n_train": len(train), "n_val": len(val), "steps": STEPS}

# step time: interleaved blocks of 20 plain Adam steps (batch 20) on the same batches
batches = [train[torch.randperm(len(train), generator=torch.Generator().manual_seed(i))[:20]] for i in range(20)]
timing = {name: [] for name in models}
built = {}
for name, make in models.items():
    torch.manual_seed(0)
    built[name] = make()
    out[f"{name}_params"] = sum(p.numel() for p in built[name].parameters())
for block in range(6):
    for name, model in built.items():
        opt = torch.optim.Adam(model.parameters(), lr=2e-3, weight_decay=5e-4)
        start = time.perf_counter()
        for b in batches:
            opt.zero_grad()
            prediction_loss(model, b).mean().backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 0.5)
            opt.step()
        if block:  # the first block warms up
            timing[name].append((time.perf_counter() - start) / len(batches))
for name, t in timing.items():
    out[f"{name}_step_ms_median"] = 1e3 * statistics.median(t)
    out[f"{name}_step_ms_range"] = [1e3 * min(t), 1e3 * max(t)]

# learning sanity: the framework's Trainer, default TrainConfig (Adam 2e-3, coupled L2 5e-4, clip 0.5, batch 20)
cv = ConstantVelocity()
out["cv_val"] = evaluate(cv, val).summary() | {"loss": prediction_loss(cv, val).mean().item()}
out["cv_train_loss"] = prediction_loss(cv, train).mean().item()
for name, make in models.items():
    torch.manual_seed(0)
    model = make()
    trainer = Trainer(model, PluginSet([]).hooks, TrainConfig(steps=STEPS, eval_every=0),
                      generator=torch.Generator().manual_seed(0))
    start = time.perf_counter()
    trainer.adapt(TaskInfo(index=0, name="square", n_tasks=1, steps=STEPS), train)
    took = time.perf_counter() - start
    with torch.no_grad():
        out[f"{name}_train_loss"] = prediction_loss(model, train).mean().item()
        out[f"{name}_val"] = evaluate(model, val).summary() | {"loss": prediction_loss(model, val).mean().item()}
    tiny = torch.finfo(torch.float32).tiny
    values = torch.cat([p.detach().flatten() for p in model.parameters()])
    out[f"{name}_trainer_s_per_step"] = took / STEPS
    out[f"{name}_share_zero_or_subnormal"] = (values.abs() < tiny).float().mean().item()
    print(name, json.dumps({k: v for k, v in out.items() if k.startswith(name)}), file=sys.stderr)
print(json.dumps(out, indent=1))
