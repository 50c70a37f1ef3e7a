"""``lstm_grid``: the paper's three-stream LSTM prediction network (after Pfeiffer et al. 2018).

Streams (sizes as in the authors' code, all configurable)::

    ego velocity  (v_t, v_{t-1} in the ego frame, 4) -> LSTM 32  --\
    grid embedding (frozen conv encoder, 64)         -> LSTM 256 ---+-> LSTM 512 -> Linear 256 -> ReLU
    social vector  (5 nearest x (dp, dv), 20)        -> LSTM 128 --/      -> Linear 30 = 15 future velocities
                   [+ distance, bearing: 35; dp and distance x social_scale]

Inputs and outputs are in the heading-aligned ego frame of the current step
(:mod:`scl_framework.features.ego_coordinates`; ``frame="world"`` disables the rotation);
the predicted velocities are rotated back to the world frame. With
``residual=True`` (default) the head predicts the *change* from the current
velocity, and a fresh model's last layer starts small (std 1e-3, not zero, so
that gradients reach every layer): it starts within millimetres per second of
the constant-velocity baseline and learns corrections to it.

Every window starts from a zero state and the loss uses every step's
prediction (real truncated BPTT). The frozen grid encoder is not a parameter
of the model: it runs inside the grid feature extractor at aggregation time.
A checkpoint (``torch.load(weights_only=True)``) holds ``options``, the
model's ``state_dict`` and the encoder's.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

import scl_framework
from scl_framework.core import schema
from scl_framework.core.atomic import save_torch
from scl_framework.core.checkpoint_io import warn_if_dead
from scl_framework.features.ego_coordinates import heading_torch, rotate_torch
from scl_framework.core.errors import UserError
from scl_framework.features.extractor import FeatureExtractor
from scl_framework.features.grid import GRID, GridFeatures, GridPatches
from scl_framework.features.social import SOCIAL, SocialFeatures
from scl_framework.features.grid_encoder import EMBEDDING, GridEncoder
from scl_framework.learning.loop_lstm import LoopLSTM
from scl_framework.learning.predictor import Predictor

DEFAULT_CHECKPOINT = Path(scl_framework.__file__).parent / "data" / "checkpoints" / "lstm_grid.pt"
STREAMS = ("ego", "grid", "social", "joint")
PREV_VEL = "prev_vel"
RESIDUAL_INIT_STD = 1e-3
"""Std of the last head layer of a fresh residual model. Not zero: a zero last layer passes no
gradient to the layers before it, and they collapse under weight decay (docs/pretraining.md)."""


class _Network(nn.Module):
    """The streams and the head on tensors [..., T, ...]; ``lstm`` = nn.LSTM or its LoopLSTM twin."""

    def __init__(self, streams: dict[str, nn.Module], head: nn.Module, horizon: int, frame: str,
                 residual: bool, social_scale: float = 1.0, social_extras: bool = False) -> None:
        super().__init__()
        for name in STREAMS:
            setattr(self, name, streams[name])
        self.head = head
        self.horizon, self.frame, self.residual = horizon, frame, residual
        self.social_scale, self.social_extras = social_scale, social_extras

    def forward(self, vel: torch.Tensor, grid: torch.Tensor, social: torch.Tensor,
                prev_vel: torch.Tensor | None = None, states: dict | None = None
                ) -> tuple[torch.Tensor, dict]:
        states = states or {}
        first = vel[..., :1, :] if prev_vel is None else prev_vel.unsqueeze(-2)
        previous = torch.cat([first, vel[..., :-1, :]], dim=-2)
        angle = heading_torch(vel) if self.frame == "ego" else torch.zeros_like(vel[..., 0])
        cos, sin = torch.cos(angle), torch.sin(angle)
        ego_vel = rotate_torch(vel, cos, -sin)
        ego_in = torch.cat([ego_vel, rotate_torch(previous, cos, -sin)], dim=-1)
        social = self._social_input(social)
        out, new = {}, {}
        out["ego"], new["ego"] = self._stream("ego", ego_in, states.get("ego"))
        out["grid"], new["grid"] = self._stream("grid", grid, states.get("grid"))
        out["social"], new["social"] = self._stream("social", social.flatten(-2), states.get("social"))
        joint, new["joint"] = self._stream("joint", torch.cat([out["ego"], out["grid"], out["social"]], -1),
                                           states.get("joint"))
        pred = self.head(joint).unflatten(-1, (self.horizon, 2))  # ego frame [..., T, H, 2]
        if self.residual:
            pred = pred + ego_vel.unsqueeze(-2)
        return rotate_torch(pred, cos.unsqueeze(-1), sin.unsqueeze(-1)), new

    def _social_input(self, social: torch.Tensor) -> torch.Tensor:
        """[..., n, 4] (dx, dy, dvx, dvy) -> [..., n, 4 or 7]: with ``social_extras`` the distance and the
        bearing (a unit vector) appended, as in the authors' code; distances (m) times ``social_scale``."""
        if self.social_extras:
            distance = social[..., :2].norm(dim=-1, keepdim=True)
            social = torch.cat([social, distance, social[..., :2] / distance.clamp_min(1e-3)], -1)
        if self.social_scale == 1.0:
            return social
        factors = torch.ones(social.shape[-1], dtype=social.dtype, device=social.device)
        factors[[0, 1, 4] if self.social_extras else [0, 1]] = self.social_scale
        return social * factors

    def _stream(self, name: str, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None
                ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """One stream's LSTM on ``x`` [n, T, in] from ``state`` ([1, n, hidden] h and c).

        A single step without autograd (streaming inference) runs ``torch.lstm_cell`` on
        the same weights: the same cell, faster than ``nn.LSTM``'s oneDNN layer for a batch of
        20 pedestrians (docs/performance.md), equal to float rounding.
        """
        lstm = getattr(self, name)
        if (state is None or x.dim() != 3 or x.shape[1] != 1 or torch.is_grad_enabled()
                or not isinstance(lstm, nn.LSTM)):
            return lstm(x, state)
        h, c = torch.lstm_cell(x[:, 0], (state[0][0], state[1][0]), lstm.weight_ih_l0, lstm.weight_hh_l0,
                               lstm.bias_ih_l0, lstm.bias_hh_l0)
        return h.unsqueeze(1), (h.unsqueeze(0), c.unsqueeze(0))


def _read_checkpoint(checkpoint: str | Path) -> dict[str, Any]:
    path = DEFAULT_CHECKPOINT if checkpoint == "default" else Path(checkpoint)
    if not path.is_file():
        raise UserError(f"{path}: checkpoint not found" + (" (rebuild it with `scl pretrain`)"
                                                          if checkpoint == "default" else ""))
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a corrupt or foreign file: say which and why, in one line
        raise UserError(f"{path}: not an lstm_grid checkpoint ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict) or not {"options", "model", "encoder"} <= set(data):
        raise UserError(f"{path}: not an lstm_grid checkpoint (needs options, model and encoder)")
    warn_if_dead(path, data["model"])
    return data


class LSTMGrid(Predictor):
    """The three-stream LSTM predictor (see module docstring).

    ``checkpoint``: ``"default"`` (the shipped pre-trained model), a path, or
    None for a random initialisation (then ``encoder`` gives the frozen grid
    encoder, else a random one). Options: ``ego``, ``grid``, ``social``,
    ``joint``, ``head`` (sizes), ``neighbours`` (5), ``frame`` ("ego"/"world"),
    ``residual`` (True), ``horizon`` (15), ``social_extras`` (False: append each neighbour's distance and
    bearing, as the authors' code does), ``social_scale`` (1.0: the factor on relative positions and
    distances; 0.25 brings metres to the scale of the velocities, docs/pretraining.md).
    """

    in_keys = [schema.OBS_VEL, GRID, SOCIAL]
    out_keys = [schema.PRED_VEL]
    decoupled_weight_decay = False
    """Online, the paper's coupled L2 (Adam + L2), so that ``scl reproduce`` runs the paper's method;
    it shrinks most pre-trained weights within one paper-budget run, and ``[train]
    decoupled_weight_decay = true`` (AdamW) keeps them (docs/predictors.md#online-weight-decay)."""

    def __init__(self, checkpoint: str | Path | None = "default", encoder: GridEncoder | None = None,
                 **options: Any) -> None:
        super().__init__()
        data = _read_checkpoint(checkpoint) if checkpoint is not None else None
        if data is not None:
            options = {**data["options"], **options}
        self.options = dict(ego=32, grid=256, social=128, joint=512, head=256, neighbours=5, frame="ego",
                            residual=True, horizon=15, social_scale=1.0, social_extras=False)
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            raise UserError(f"unknown lstm_grid option(s): {', '.join(unknown)}; known: {', '.join(self.options)}")
        self.options.update(options)
        o = self.options
        self.horizon = int(o["horizon"])
        lstm = lambda i, h: nn.LSTM(i, h, batch_first=True)  # noqa: E731
        streams = {"ego": lstm(4, o["ego"]), "grid": lstm(EMBEDDING, o["grid"]),
                   "social": lstm((7 if o["social_extras"] else 4) * o["neighbours"], o["social"]),
                   "joint": lstm(o["ego"] + o["grid"] + o["social"], o["joint"])}
        head = nn.Sequential(nn.Linear(o["joint"], o["head"]), nn.ReLU(), nn.Linear(o["head"], 2 * self.horizon))
        self.net = _Network(streams, head, self.horizon, o["frame"], bool(o["residual"]), float(o["social_scale"]),
                            bool(o["social_extras"]))
        frozen = GridEncoder()
        if data is not None:
            self.net.load_state_dict(data["model"])
            frozen.load_state_dict(data["encoder"])
        else:
            if o["residual"]:  # start within millimetres per second of constant velocity
                nn.init.normal_(head[-1].weight, std=RESIDUAL_INIT_STD)
                nn.init.zeros_(head[-1].bias)
            if encoder is not None:
                frozen.load_state_dict(encoder.state_dict())
        # plain attributes, not submodules: the frozen encoder is feature extraction, not a model parameter
        self.__dict__["encoder"] = frozen.requires_grad_(False).eval()
        self.__dict__["_extractors"] = (SocialFeatures(o["neighbours"], o["frame"]),
                                        GridFeatures(frozen, GridPatches(frame=o["frame"])))

    def feature_extractors(self) -> Sequence[FeatureExtractor]:
        return self._extractors

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        pred, _ = self.net(td.get(schema.OBS_VEL), td.get(GRID), td.get(SOCIAL))
        td.set(schema.PRED_VEL, pred)
        return td

    def vmappable(self) -> nn.Module:
        """A twin with the same parameters (shared tensors, same names) whose LSTMs are matmuls."""
        return _Twin(self)

    def initial_state(self, obs: TensorDictBase) -> TensorDictBase:
        """Zero LSTM states for new tracks [n]; the previous velocity of a new track is its own."""
        n = obs.batch_size[0]
        zeros = {f"{k}_{name}": torch.zeros(n, self.options[name]) for name in STREAMS for k in "hc"}
        return TensorDict({**zeros, PREV_VEL: obs.get(schema.OBS_VEL).clone()}, batch_size=[n])

    def step(self, obs: TensorDictBase, state: TensorDictBase | None) -> tuple[torch.Tensor, TensorDictBase]:
        """One frame of streaming inference for n pedestrians: ([n, H, 2] velocities, next state [n])."""
        state = self.initial_state(obs) if state is None else state
        states = {name: (state.get(f"h_{name}").unsqueeze(0), state.get(f"c_{name}").unsqueeze(0))
                  for name in STREAMS}
        pred, new = self.net(obs.get(schema.OBS_VEL).unsqueeze(1), obs.get(GRID).unsqueeze(1),
                             obs.get(SOCIAL).unsqueeze(1), state.get(PREV_VEL), states)
        out = {f"{k}_{name}": new[name][i][0] for name in STREAMS for i, k in enumerate("hc")}
        out[PREV_VEL] = obs.get(schema.OBS_VEL).clone()
        return pred[:, -1], TensorDict(out, batch_size=obs.batch_size)

    def checkpoint(self, **meta: Any) -> dict[str, Any]:
        """What :meth:`save` writes: options, model and encoder weights, and ``meta``."""
        return {"options": dict(self.options), "model": self.net.state_dict(),
                "encoder": self.encoder.state_dict(), "meta": meta}

    def save(self, path: str | Path, **meta: Any) -> Path:
        return save_torch(self.checkpoint(**meta), path)


class _Twin(nn.Module):
    """The vmap-friendly twin of an :class:`LSTMGrid`: same parameter names, shared tensors."""

    def __init__(self, model: LSTMGrid) -> None:
        super().__init__()
        net = model.net
        streams = {name: LoopLSTM(getattr(net, name)) for name in STREAMS}
        self.net = _Network(streams, net.head, net.horizon, net.frame, net.residual, net.social_scale,
                            net.social_extras)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        pred, _ = self.net(td.get(schema.OBS_VEL), td.get(GRID), td.get(SOCIAL))
        td.set(schema.PRED_VEL, pred)
        return td
