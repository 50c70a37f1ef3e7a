"""``attention``: a small attention predictor over the ego history, the nearest neighbours and the grid.

A second learned family beside the paper's ``lstm_grid``, with another inductive
bias: no recurrence, a query (the pedestrian's current velocity) that attends
over a set of tokens, all in the heading-aligned ego frame of the current step::

    tokens  ego history: the last W=8 velocities (1.6 s), each + its age   -> Linear 64
            neighbours:  5 nearest x (dx, dy, dvx, dvy, distance)         -> Linear 64
            grid:        64-d frozen-encoder embedding (option grid=True) -> Linear 64
            (LayerNorm without parameters)
    query   current ego-frame velocity                                    -> Linear 64
    2 x [query cross-attends the tokens (4 heads) + feed-forward 64-128-64], pre-norm residual
    head    LayerNorm -> Linear 128 -> GELU -> Linear 30 = 15 future velocities (change from the
            current velocity), rotated back to the world frame

Why this shape:

- **Streaming = batch by construction.** The prediction at a step depends on the
  last W frames only (history slots before the track's or window's start are
  masked out), so the streaming state is a rolling buffer of W-1 velocities per
  track and ``step()`` computes exactly what ``forward`` computes for that step.
- **Cost linear in the tokens.** The tokens are already relative to the query
  pedestrian (ego frame, relative neighbour vectors), so only the query attends;
  there is no token-token self-attention. About 0.1 M parameters (limit 1 M).
- **Every strategy, EWC's per-example importances included.** Every trainable
  parameter sits in a plain ``nn.Linear`` (the layer norms have no parameters),
  so :mod:`scl_framework.learning.per_example` takes its fast "activations" path,
  and the model itself vectorises under ``torch.func.vmap`` (``vmappable()`` is
  the model).
- **A constant-velocity start that still learns.** The head predicts the change
  from the current velocity, and its last layer starts *small* (std 1e-3, zero
  bias), not zero: a fresh model is within a few mm/s of constant velocity, yet
  every layer gets a gradient from the first step. (A zero last layer blocks the
  gradient to every earlier layer; with coupled weight decay those layers then
  decay to subnormal floats, docs/pretraining.md.)

Checkpoints (``save``/``checkpoint``, read with ``torch.load(weights_only=True)``)
hold ``options``, the model's ``state_dict``, the frozen grid ``encoder``'s (when
``grid=True``) and ``meta``; options given beside a checkpoint override its own.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn

import scl_framework
from scl_framework.core import schema
from scl_framework.core.atomic import save_torch
from scl_framework.core.checkpoint_io import warn_if_dead
from scl_framework.core.errors import UserError
from scl_framework.features.ego_coordinates import heading_torch, rotate_torch
from scl_framework.features.extractor import FeatureExtractor
from scl_framework.features.grid import GRID, GridFeatures, GridPatches
from scl_framework.features.grid_encoder import EMBEDDING, GridEncoder
from scl_framework.features.social import FRAMES, SOCIAL, SocialFeatures
from scl_framework.learning.predictor import Predictor

DEFAULT_CHECKPOINT = Path(scl_framework.__file__).parent / "data" / "checkpoints" / "attention.pt"
DEFAULTS: dict[str, Any] = dict(history=8, neighbours=5, dim=64, heads=4, layers=2, ff=128, head=128, grid=True,
                                frame="ego", horizon=15)
"""The architecture options and their defaults (module docstring)."""
HISTORY, VALID = "history", "valid"
"""Streaming state keys: the previous W-1 world velocities [n, W-1, 2] and which are real [n, W-1]."""
POSITION_SCALE = 0.25
"""Relative positions (m) are scaled by this before their embedding: the neighbourhood is ~8 m."""
HEAD_INIT_STD = 1e-3
"""Std of the head's last weights at initialisation: near constant velocity, but not zero."""


class _Attend(nn.Module):
    """One pre-norm block: the query cross-attends the tokens, then a feed-forward layer."""

    def __init__(self, dim: int, heads: int, ff: int) -> None:
        super().__init__()
        if dim % heads:
            raise UserError(f"attention option dim ({dim}) must be a multiple of heads ({heads})")
        self.heads = heads
        self.query = nn.Linear(dim, dim)
        self.key_value = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)
        self.ff = nn.Sequential(nn.Linear(dim, ff), nn.GELU(), nn.Linear(ff, dim))

    def forward(self, x: torch.Tensor, tokens: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """x [..., d], tokens [..., S, d] (normalised), valid [..., S] bool -> x [..., d]."""
        d = x.shape[-1]
        q = self.query(F.layer_norm(x, (d,))).unflatten(-1, (self.heads, -1))  # [..., h, e]
        k, v = self.key_value(tokens).unflatten(-1, (2, self.heads, -1)).unbind(-3)  # [..., S, h, e]
        scores = torch.einsum("...he,...she->...hs", q, k) / math.sqrt(q.shape[-1])
        scores = scores.masked_fill(~valid.unsqueeze(-2), float("-inf"))
        attended = torch.einsum("...hs,...she->...he", scores.softmax(-1), v).flatten(-2)
        x = x + self.out(attended)
        return x + self.ff(F.layer_norm(x, (d,)))


class _Network(nn.Module):
    """Tokens, query, blocks and head on tensors with any leading dims (module docstring)."""

    def __init__(self, o: dict[str, Any]) -> None:
        super().__init__()
        d, self.horizon, self.frame = int(o["dim"]), int(o["horizon"]), o["frame"]
        self.history = int(o["history"])
        self.history_embed = nn.Linear(2 + self.history, d)  # velocity + one-hot age
        self.neighbour_embed = nn.Linear(5, d)
        self.grid_embed = nn.Linear(EMBEDDING, d) if o["grid"] else None
        self.query_embed = nn.Linear(2, d)
        self.blocks = nn.ModuleList(_Attend(d, int(o["heads"]), int(o["ff"])) for _ in range(int(o["layers"])))
        self.head = nn.Sequential(nn.Linear(d, int(o["head"])), nn.GELU(), nn.Linear(int(o["head"]), 2 * self.horizon))
        nn.init.normal_(self.head[-1].weight, std=HEAD_INIT_STD)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, history: torch.Tensor, valid: torch.Tensor, social: torch.Tensor,
                grid: torch.Tensor | None) -> torch.Tensor:
        """history [..., W, 2] world velocities (the last is the current one), valid [..., W] bool,
        social [..., K, 4], grid [..., 64] or None -> [..., H, 2] predicted world velocities."""
        vel = history[..., -1, :]
        angle = heading_torch(vel) if self.frame == "ego" else torch.zeros_like(vel[..., 0])
        cos, sin = torch.cos(angle), torch.sin(angle)
        past = rotate_torch(history, cos.unsqueeze(-1), -sin.unsqueeze(-1))  # into the current ego frame
        ego_vel = past[..., -1, :]
        age = torch.eye(self.history, dtype=past.dtype, device=past.device).expand(*past.shape[:-1], self.history)
        tokens = [self.history_embed(torch.cat([past, age], -1))]
        relative = social[..., :2] * POSITION_SCALE
        tokens.append(self.neighbour_embed(torch.cat([relative, social[..., 2:],
                                                      relative.norm(dim=-1, keepdim=True)], -1)))
        masks = [valid, torch.ones_like(social[..., 0], dtype=torch.bool)]
        if self.grid_embed is not None:
            tokens.append(self.grid_embed(grid).unsqueeze(-2))
            masks.append(torch.ones_like(grid[..., :1], dtype=torch.bool))
        tokens_ = torch.cat(tokens, -2)
        tokens_ = F.layer_norm(tokens_, tokens_.shape[-1:])
        mask = torch.cat(masks, -1)
        x = self.query_embed(ego_vel)
        for block in self.blocks:
            x = block(x, tokens_, mask)
        change = self.head(F.layer_norm(x, x.shape[-1:])).unflatten(-1, (self.horizon, 2))
        pred = change + ego_vel.unsqueeze(-2)  # ego frame [..., H, 2]
        return rotate_torch(pred, cos[..., None], sin[..., None])


def _read_checkpoint(checkpoint: str | Path) -> dict[str, Any]:
    default = checkpoint == "default"
    path = DEFAULT_CHECKPOINT if default else Path(checkpoint)
    if not path.is_file():
        raise UserError(f"{path}: checkpoint not found" + (
            " (no attention checkpoint is shipped yet: build one with `scl pretrain`, or set the predictor "
            "option checkpoint = \"none\" for a fresh model)" if default else ""))
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a corrupt or foreign file: say which and why, in one line
        raise UserError(f"{path}: not an attention checkpoint ({str(exc).splitlines()[0]})") from None
    if (not isinstance(data, dict) or not {"options", "model"} <= set(data) or not isinstance(data["options"], dict)
            or (data["options"].get("grid", DEFAULTS["grid"]) and "encoder" not in data)):
        raise UserError(f"{path}: not an attention checkpoint (needs options, model and, with the grid, encoder)")
    foreign = sorted(set(data["options"]) - set(DEFAULTS))
    if foreign:  # e.g. an lstm_grid checkpoint, which has the same three parts
        raise UserError(f"{path}: not an attention checkpoint (options {', '.join(foreign)} are not attention's)")
    warn_if_dead(path, data["model"])
    return data


@dataclass(frozen=True)
class AttentionOptions:
    """What ``attention`` can be told (``predictor_options``). ``checkpoint``: ``"default"`` (the
    shipped pre-trained model; a one-line ``UserError`` until one is shipped), a path, or None /
    ``"none"`` for a fresh model (then ``encoder`` gives the frozen grid encoder, else a random one).
    Every other option left as None takes the checkpoint's value, else its default
    (:data:`DEFAULTS`): ``history`` (W, steps of ego history), ``neighbours``, ``dim``, ``heads``,
    ``layers``, ``ff``, ``head`` (sizes), ``grid`` (use the occupancy-grid embedding), ``frame``
    ("ego"/"world"), ``horizon``."""

    checkpoint: str | Path | None = "default"
    encoder: GridEncoder | None = None
    history: int | None = None
    neighbours: int | None = None
    dim: int | None = None
    heads: int | None = None
    layers: int | None = None
    ff: int | None = None
    head: int | None = None
    grid: bool | None = None
    frame: str | None = None
    horizon: int | None = None


class AttentionPredictor(Predictor):
    """The attention predictor (see the module docstring), built from its :class:`AttentionOptions`."""

    in_keys = [schema.OBS_VEL, SOCIAL, GRID]
    out_keys = [schema.PRED_VEL]
    decoupled_weight_decay = True
    """Online, the paper's coupled L2 shrinks half or more of the pre-trained weights below a tenth within
    one paper-budget run (docs/predictors.md#online-weight-decay): AdamW by default."""

    def __init__(self, options: AttentionOptions = AttentionOptions()) -> None:
        super().__init__()
        checkpoint, encoder = options.checkpoint, options.encoder
        fresh = checkpoint is None or str(checkpoint).lower() == "none"
        data = None if fresh else _read_checkpoint(checkpoint)
        given = {name: getattr(options, name) for name in DEFAULTS}
        self.options = {**DEFAULTS, **(data["options"] if data else {}),
                        **{k: v for k, v in given.items() if v is not None}}
        o = self.options
        if o["frame"] not in FRAMES:
            raise UserError(f"attention option frame must be one of {', '.join(FRAMES)}, got {o['frame']!r}")
        if min(int(o[k]) for k in ("history", "neighbours", "dim", "heads", "layers", "ff", "head", "horizon")) < 1:
            raise UserError("attention options history, neighbours, dim, heads, layers, ff, head and horizon "
                            "must be >= 1")
        self.horizon = int(o["horizon"])
        self.in_keys = [schema.OBS_VEL, SOCIAL] + ([GRID] if o["grid"] else [])
        self.net = _Network(o)
        frozen = GridEncoder()
        if data is not None:
            try:
                self.net.load_state_dict(data["model"])
            except RuntimeError as exc:
                chosen = {k: v for k, v in given.items() if v is not None}
                raise UserError(f"{checkpoint}: does not fit the options {chosen} "
                                f"({str(exc).splitlines()[0]})") from None
            if o["grid"]:
                frozen.load_state_dict(data["encoder"])
        elif encoder is not None:
            frozen.load_state_dict(encoder.state_dict())
        extractors: list[FeatureExtractor] = [SocialFeatures(int(o["neighbours"]), o["frame"])]
        if o["grid"]:
            extractors.append(GridFeatures(frozen, GridPatches(frame=o["frame"])))
        # plain attributes, not submodules: the frozen encoder is feature extraction, not a model parameter
        self.__dict__["encoder"] = frozen.requires_grad_(False).eval()
        self.__dict__["_extractors"] = tuple(extractors)

    def feature_extractors(self) -> Sequence[FeatureExtractor]:
        return self._extractors

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        """[B, T] windows: at every step t the last W velocities up to t (those before the window
        are masked, as a new track's are when streaming) -> ``("pred", "vel")`` [B, T, H, 2]."""
        vel = td.get(schema.OBS_VEL)
        T, W = vel.shape[-2], self.net.history
        index = torch.arange(T, device=vel.device)[:, None] - (W - 1) + torch.arange(W, device=vel.device)
        history = vel[..., index.clamp(min=0), :]  # [..., T, W, 2], oldest first
        valid = (index >= 0).expand(*vel.shape[:-2], T, W)
        grid = td.get(GRID) if self.options["grid"] else None
        td.set(schema.PRED_VEL, self.net(history, valid, td.get(SOCIAL), grid))
        return td

    def initial_state(self, obs: TensorDictBase) -> TensorDictBase:
        """New tracks [n]: an empty history (W-1 masked slots)."""
        n, W = obs.batch_size[0], self.net.history
        vel = obs.get(schema.OBS_VEL)
        return TensorDict({HISTORY: vel.new_zeros(n, W - 1, 2),
                           VALID: torch.zeros(n, W - 1, dtype=torch.bool, device=vel.device)}, batch_size=[n])

    def step(self, obs: TensorDictBase, state: TensorDictBase | None) -> tuple[torch.Tensor, TensorDictBase]:
        """One frame for n tracked pedestrians: ([n, H, 2] velocities, the rolled history [n])."""
        state = self.initial_state(obs) if state is None else state
        vel = obs.get(schema.OBS_VEL)
        history = torch.cat([state.get(HISTORY), vel.unsqueeze(1)], 1)
        valid = torch.cat([state.get(VALID), torch.ones_like(vel[:, :1], dtype=torch.bool)], 1)
        grid = obs.get(GRID) if self.options["grid"] else None
        pred = self.net(history, valid, obs.get(SOCIAL), grid)
        return pred, TensorDict({HISTORY: history[:, 1:], VALID: valid[:, 1:]}, batch_size=obs.batch_size)

    def checkpoint(self, **meta: Any) -> dict[str, Any]:
        """What :meth:`save` writes: options, model (and grid encoder) weights, and ``meta``."""
        data = {"options": dict(self.options), "model": self.net.state_dict(), "meta": meta}
        if self.options["grid"]:
            data["encoder"] = self.encoder.state_dict()
        return data

    def save(self, path: str | Path, **meta: Any) -> Path:
        return save_torch(self.checkpoint(**meta), path)
