"""The frozen convolutional encoder of occupancy patches, and how it is trained.

Architecture as in the authors' code: Conv 1->64 k5 s2, Conv 64->32 k3 s2,
Conv 32->8 k3 s2 (60 x 60 -> 8 x 8 x 8 = 512), Linear 512 -> 64. It is trained
as an autoencoder (a mirrored transposed-convolution decoder, binary
cross-entropy on the cells) and then frozen; only the encoder is kept.

ETH/UCY comes without maps, so the patches it is trained on are cut from
*randomly generated* maps (:func:`random_map`): rectangles (walls, boxes),
octagonal pillars and corridors, at random positions and headings of
pedestrians standing in free space, through the same
:class:`~scl_framework.features.grid.GridPatches` the features use.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from scl_framework.core.frame import Frame
from scl_framework.core.maps import OccupancyMap

EMBEDDING = 64


class GridEncoder(nn.Module):
    """[N, cells, cells] occupancy (0/1) -> [N, 64] embedding. ``cells`` must be 60."""

    def __init__(self, embedding: int = EMBEDDING) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(1, 64, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(64, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 8, 3, stride=2, padding=1), nn.ReLU(),
        )
        self.linear = nn.Linear(512, embedding)

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.linear(self.conv(patches.unsqueeze(1)).flatten(1))


class _Decoder(nn.Module):
    def __init__(self, embedding: int = EMBEDDING) -> None:
        super().__init__()
        self.linear = nn.Linear(embedding, 512)
        self.deconv = nn.Sequential(
            nn.ReLU(), nn.ConvTranspose2d(8, 32, 3, stride=2, padding=1),  # 8 -> 15
            nn.ReLU(), nn.ConvTranspose2d(32, 64, 3, stride=2, padding=1, output_padding=1),  # -> 30
            nn.ReLU(), nn.ConvTranspose2d(64, 1, 5, stride=2, padding=2, output_padding=1),  # -> 60
        )

    def forward(self, code: torch.Tensor) -> torch.Tensor:
        return self.deconv(self.linear(code).view(-1, 8, 8, 8)).squeeze(1)  # logits


def random_map(rng: np.random.Generator, size_m: float = 24.0, resolution: float = 0.1) -> OccupancyMap:
    """A random indoor-like map: boxes, octagonal pillars, a corridor, an outer wall or not."""
    cells = int(round(size_m / resolution))
    yy, xx = np.mgrid[0:cells, 0:cells] * resolution + resolution / 2
    occupied = np.zeros((cells, cells), bool)
    for _ in range(rng.integers(0, 6)):  # axis-aligned boxes and thin walls
        x0, y0 = rng.uniform(0, size_m, 2)
        w, h = (rng.uniform(0.2, 0.5), rng.uniform(1, 8)) if rng.random() < 0.5 else rng.uniform(0.5, 4, 2)
        if rng.random() < 0.5:
            w, h = h, w
        occupied |= (xx >= x0) & (xx < x0 + w) & (yy >= y0) & (yy < y0 + h)
    for _ in range(rng.integers(0, 6)):  # octagonal pillars (|x| + |y| and max norm)
        cx, cy = rng.uniform(0, size_m, 2)
        r = rng.uniform(0.5, 1.5)
        dx, dy = np.abs(xx - cx), np.abs(yy - cy)
        occupied |= (np.maximum(dx, dy) <= r) & (dx + dy <= r * 1.414)
    if rng.random() < 0.4:  # a straight corridor of random width and direction
        angle, width = rng.uniform(0, np.pi), rng.uniform(2, 6)
        offset = (xx - size_m / 2) * -np.sin(angle) + (yy - size_m / 2) * np.cos(angle)
        occupied |= np.abs(offset) > width / 2
    if rng.random() < 0.3:  # an enclosing wall
        margin = rng.uniform(1, 6)
        occupied |= (xx < margin) | (yy < margin) | (xx > size_m - margin) | (yy > size_m - margin)
    return OccupancyMap(occupied, resolution)


def random_patches(patcher, rng: np.random.Generator, count: int, per_map: int = 32) -> np.ndarray:
    """``count`` patches [count, cells, cells] at free positions of random maps, random headings."""
    out = []
    while sum(len(p) for p in out) < count:
        occupancy = random_map(rng)
        x_max = occupancy.extent[1]
        points = rng.uniform(0, x_max, (per_map * 4, 2))
        points = points[~occupancy.is_occupied(points)][:per_map]
        if len(points) == 0:
            continue
        angle = rng.uniform(-np.pi, np.pi, len(points))
        speed = rng.uniform(0.5, 1.8, len(points))
        velocities = np.stack([np.cos(angle), np.sin(angle)], 1) * speed[:, None]
        frame = Frame(0.0, np.arange(len(points)), points, velocities, occupancy)
        out.append(patcher.patches(frame))
    return np.concatenate(out)[:count]


def train_grid_encoder(patcher, steps: int = 300, batch_size: int = 32, seed: int = 0,
                       lr: float = 1e-3) -> tuple[GridEncoder, float]:
    """Train the autoencoder on random-map patches; returns (frozen encoder, final loss)."""
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    encoder, decoder = GridEncoder(), _Decoder()
    optimizer = torch.optim.Adam([*encoder.parameters(), *decoder.parameters()], lr=lr)
    pool = torch.from_numpy(random_patches(patcher, rng, max(batch_size * 50, 2048)).astype(np.float32))
    generator = torch.Generator().manual_seed(seed)
    loss = torch.tensor(float("nan"))
    for _ in range(steps):
        batch = pool[torch.randint(len(pool), (batch_size,), generator=generator)]
        loss = nn.functional.binary_cross_entropy_with_logits(decoder(encoder(batch)), batch)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    encoder.requires_grad_(False).eval()
    return encoder, loss.item()
