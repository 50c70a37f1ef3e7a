"""The pre-training recipe experiments of docs/pretraining.md, for lstm_grid: one configuration per call.

A bare training loop (no tracking, no state file) over cached examples, so that many variants are
cheap to compare; every row of the table in docs/pretraining.md is one call, e.g.::

    python examples/pretraining_recipe.py --name x4 --loss dist --opt adamw --lr 1e-3 --sched cosine \
        --stride 5 --mirror --epochs 5 --train biwi_hotel,students001,crowds_zara01 \
        --val uni_examples,crowds_zara02

It prints one JSON line per epoch (training loss, validation ADE/FDE, per validation scene) and
never looks at a test scene unless ``--test`` is given. The winning recipe is ``scl pretrain``'s
default; use ``scl pretrain`` to make a checkpoint.
"""
import argparse, json, math, sys, time, dataclasses
from pathlib import Path
import torch
from scl_framework.core.numerics import subnormals_flushed
from scl_framework.core.frame import Frame
from scl_framework.features.grid import GridPatches
from scl_framework.features.grid_encoder import train_grid_encoder
from scl_framework.pipeline.aggregation import TaskAggregator
from scl_framework.sources.eth_ucy import DATA_DIR, load_scene, scene_path
from scl_framework.learning.metrics import evaluate, prediction_loss
from scl_framework.predictors.lstm_grid import LSTMGrid
from scl_framework.core import schema
from scl_framework.drivers.pretraining import backwards, mirrored, scaled

p = argparse.ArgumentParser()
p.add_argument("--name", required=True)
p.add_argument("--epochs", type=int, default=10)
p.add_argument("--stride", type=int, default=10)
p.add_argument("--lr", type=float, default=2e-3)
p.add_argument("--wd", type=float, default=5e-4)
p.add_argument("--opt", default="adam")  # adam (coupled L2) | adamw
p.add_argument("--init", default="small")  # zero (the old start) | small (std 1e-3, today's)
p.add_argument("--mirror", action="store_true")
p.add_argument("--sched", default="none")  # none | cosine
p.add_argument("--test", action="store_true")
p.add_argument("--loss", default="vel")
p.add_argument("--evals", type=int, default=1)
p.add_argument("--threads", type=int, default=1)
p.add_argument("--opts", default="{}")
p.add_argument("--cache", default="recipe-cache", help="folder for the aggregated examples")
p.add_argument("--out", default=".", help="folder for NAME.json and NAME.pt")
p.add_argument("--train", default="biwi_hotel,students001,crowds_zara01,crowds_zara02")
p.add_argument("--val", default="uni_examples")
p.add_argument("--val_stride", type=int, default=5)
p.add_argument("--dropout", type=float, default=0.0, help="dropout on the joint LSTM's and the head's inputs")
p.add_argument("--ema", type=float, default=0.0, help="also evaluate an exponential moving average of the weights")
p.add_argument("--last", type=int, default=0, help="loss on the last k steps of each window only (0: all)")
p.add_argument("--batch", type=int, default=20)
p.add_argument("--social_drop", type=float, default=0.0, help="dropout on the social stream's input (1: no social input)")
p.add_argument("--reverse", action="store_true", help="also every training scene played backwards in time")
p.add_argument("--scales", default="", help="also every training scene scaled by these factors, e.g. 0.75,1.33")
a = p.parse_args()
torch.set_num_threads(a.threads)
TRAIN = a.train.split(",")
VALS = a.val.split(",")
TEST = ["biwi_eth", "students003", "crowds_zara03"]
cache = Path(a.cache); cache.mkdir(parents=True, exist_ok=True)
torch.manual_seed(0)
encoder, _ = train_grid_encoder(GridPatches(), steps=300, seed=0)

def frames(scene, mirror, scale=1.0):
    fs = load_scene(scene_path(DATA_DIR, scene))
    return scaled(mirrored(fs) if mirror else fs, scale) if mirror or scale != 1.0 else fs

def examples(scenes, stride, mirror, model, scale=1.0, reverse=False):
    key = cache / f"{'-'.join(scenes)}_s{stride}_m{int(mirror)}{f'_x{scale:g}' if scale != 1.0 else ''}{'_r' if reverse else ''}.pt"
    if key.exists():
        return torch.load(key, weights_only=False)
    parts = []
    for i, s in enumerate(scenes):
        for m in ([False, True] if mirror else [False]):
            agg = TaskAggregator(model.feature_extractors(), t_tbptt=15, t_pred=15, stride=stride, task_index=i)
            fs = frames(s, m, scale)
            ex = agg.extend(backwards(fs) if reverse else fs).examples()
            if len(ex): parts.append(ex)
    ex = torch.cat(parts, 0)
    torch.save(ex, key)
    return ex

opts = json.loads(a.opts)
model = LSTMGrid(checkpoint=None, encoder=encoder, **opts)
if a.init == "small":
    torch.nn.init.normal_(model.net.head[-1].weight, std=1e-3)
if a.dropout:
    drop = lambda module, args: (torch.nn.functional.dropout(args[0], a.dropout, module.training),) + args[1:]  # noqa: E731
    model.net.joint.register_forward_pre_hook(drop)
    model.net.head.register_forward_pre_hook(drop)
if a.social_drop:
    model.net.social.register_forward_pre_hook(
        lambda module, args: ((torch.zeros_like(args[0]) if a.social_drop >= 1 else
                               torch.nn.functional.dropout(args[0], a.social_drop, module.training)),) + args[1:])
ema = (torch.optim.swa_utils.AveragedModel(model.net, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(a.ema))
       if a.ema else None)
shadow = LSTMGrid(checkpoint=None, encoder=encoder, **opts) if a.ema else None
with subnormals_flushed():
    t0 = time.perf_counter()
    train = examples(TRAIN, a.stride, a.mirror, model)
    if a.reverse:
        train = torch.cat([train, examples(TRAIN, a.stride, a.mirror, model, reverse=True)], 0)
    if a.scales:
        train = torch.cat([train] + [examples(TRAIN, a.stride, a.mirror, model, float(k)) for k in a.scales.split(",")], 0)
    vals = {v: examples([v], a.val_stride, False, model) for v in VALS}
    val = torch.cat(list(vals.values()), 0)
    print(f"{a.name}: {len(train)} train {len(val)} val, data {time.perf_counter()-t0:.0f}s", file=sys.stderr, flush=True)
    params = [q for q in model.parameters() if q.requires_grad]
    if a.opt == "adam":
        opt = torch.optim.Adam(params, lr=a.lr, weight_decay=a.wd, fused=True)
    else:
        opt = torch.optim.AdamW(params, lr=a.lr, weight_decay=a.wd, fused=True)
    steps_per_epoch = math.ceil(len(train) / a.batch)
    total = steps_per_epoch * a.epochs
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, total) if a.sched == "cosine" else None
    g = torch.Generator().manual_seed(0)
    fresh = LSTMGrid(checkpoint=None, encoder=encoder, **opts); torch.nn.init.zeros_(fresh.net.head[-1].weight)
    cv = evaluate(fresh, val).summary()
    cv["per"] = {k: round(evaluate(fresh, x).summary()["ade"], 4) for k, x in vals.items()}
    print("cv", json.dumps(cv), file=sys.stderr, flush=True)
    log = {"name": a.name, "args": vars(a), "cv_val": cv, "epochs": []}
    best = (1e9, None)
    for epoch in range(a.epochs):
        t1 = time.perf_counter(); model.train(); losses = []
        perm = torch.randperm(len(train), generator=g)
        for s in range(steps_per_epoch):
            batch = train[perm[s*a.batch:(s+1)*a.batch]]
            if a.loss == "vel":
                loss = prediction_loss(model, batch).mean()
            else:
                pred = model(batch.exclude(schema.PRED)).get(schema.PRED_VEL)
                err = torch.cumsum(pred - batch.get(schema.TARGET_VEL), dim=-2) * 0.2
                if a.last:
                    err = err[:, -a.last:]
                loss = err.pow(2).sum(-1).add(1e-6).sqrt().mean() if a.loss == "dist" else err.pow(2).sum(-1).mean()
            opt.zero_grad(); loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 0.5); opt.step()
            if sched: sched.step()
            if ema is not None: ema.update_parameters(model.net)
            losses.append(loss.item())
        v = evaluate(model, val).summary()
        per = {k: round(evaluate(model, x).summary()["ade"], 4) for k, x in vals.items()}
        sub = sum(((t != 0) & (t.abs() < torch.finfo(torch.float32).tiny)).sum().item() for t in model.net.state_dict().values())
        n = sum(t.numel() for t in model.net.state_dict().values())
        e = {"epoch": epoch + 1, "loss": sum(losses)/len(losses), "val_ade": v["ade"], "val_fde": v["fde"],
             "per": per, "sec": time.perf_counter() - t1, "subnormal": sub / n}
        if ema is not None:
            shadow.net.load_state_dict(ema.module.state_dict())
            ve = evaluate(shadow, val).summary()
            e["ema_ade"], e["ema_fde"] = ve["ade"], ve["fde"]
            e["ema_per"] = {k: round(evaluate(shadow, x).summary()["ade"], 4) for k, x in vals.items()}
        log["epochs"].append(e)
        print(json.dumps(e), file=sys.stderr, flush=True)
        if v["ade"] < best[0]:
            best = (v["ade"], {k: t.clone() for k, t in model.net.state_dict().items()})
    log["best_val_ade"] = best[0]
    if a.test:
        model.net.load_state_dict(best[1])
        test = examples(TEST, 5, False, model)
        log["test"] = evaluate(model, test).summary()
        log["cv_test"] = evaluate(LSTMGrid(checkpoint=None, encoder=encoder, **opts), test).summary()
    torch.save({"options": model.options, "model": best[1], "encoder": encoder.state_dict()}, str(Path(a.out) / f"{a.name}.pt"))
    print(json.dumps({k: v for k, v in log.items() if k != "epochs"}), flush=True)
    (Path(a.out) / f"{a.name}.json").write_text(json.dumps(log, indent=1))
