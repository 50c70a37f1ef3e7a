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

:class:`LookupGridEncoder` evaluates a frozen :class:`GridEncoder` on 0/1
patches through lookup tables of its first two layers (below): the offline
aggregation of a whole task encodes tens of thousands of patches, and the
dense first two convolutions are ~97 % of the encoder's multiply-adds.
"""
from __future__ import annotations

import threading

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


class LookupGridEncoder:
    """``lookup(patches) -> [N, 64]``: a frozen :class:`GridEncoder` on [N, 60, 60] 0/1 patches, by table.

    Every output of the first convolution (5 x 5, stride 2, padding 2) sees a 5 x 5
    window of 0/1 cells, a 25-bit *code*; the walls of a map give only a few thousand
    distinct codes among the millions of windows of a task. For each code seen, the
    table holds the first layer's activation (64 values, after the ReLU) already
    multiplied by each of the second convolution's 3 x 3 kernel offsets (9 x 32
    values). An output of the second convolution is then the sum of 9 table rows,
    one ``embedding_bag`` (a zero row where its window reaches the padding), instead
    of 576 x 32 multiply-adds; the third convolution and the linear layer run as in
    the encoder. Codes are found exactly (0/1 cells times powers of two, integers
    far below float32's 2**24); the result equals ``encoder(patches)`` within float
    rounding (the sums run in another order).

    The tables grow as new codes appear (a two-level index: the 15 bits of the
    window's top three rows pick a block of 1024 slots for the 10 bits of its bottom
    two rows; memory grows with the codes seen, not with 2**25) and are rebuilt if
    the encoder's weights change.
    """

    def __init__(self, encoder: "GridEncoder") -> None:
        if not self.supports(encoder):
            raise ValueError("LookupGridEncoder needs a GridEncoder of the standard architecture")
        self.encoder = encoder
        self._lock = threading.Lock()
        """Guards the tables: threads may encode chunks at once (they look codes up, and add them, in turn)."""
        self._reset()

    def __getstate__(self) -> dict:
        """Copies and pickles (a deep copy of a model copies its extractors) get a lock of their own."""
        state = dict(self.__dict__)
        del state["_lock"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @staticmethod
    def supports(encoder: nn.Module) -> bool:
        """Whether ``encoder`` has the layers this evaluation assumes (a :class:`GridEncoder` as built here)."""
        if not isinstance(encoder, GridEncoder) or len(encoder.conv) != 6:
            return False
        first, second = encoder.conv[0], encoder.conv[2]
        return (isinstance(first, nn.Conv2d) and isinstance(second, nn.Conv2d)
                and (first.in_channels, first.kernel_size, first.stride, first.padding) == (1, (5, 5), (2, 2), (2, 2))
                and (second.kernel_size, second.stride, second.padding) == ((3, 3), (2, 2), (1, 1))
                and first.padding_mode == second.padding_mode == "zeros"
                and isinstance(encoder.conv[1], nn.ReLU) and isinstance(encoder.conv[3], nn.ReLU)
                and first.groups == second.groups == 1 and first.dilation == second.dilation == (1, 1))

    @torch.no_grad()
    def __call__(self, patches: np.ndarray | torch.Tensor) -> torch.Tensor:
        """[N, 60, 60] 0/1 patches (bool or float) -> [N, 64] embeddings (float32)."""
        patches = torch.as_tensor(patches)
        if patches.dim() != 3 or patches.shape[1:] != (_CELLS, _CELLS):
            raise ValueError(f"patches must be [N, {_CELLS}, {_CELLS}], got {list(patches.shape)}")
        n = len(patches)
        top, bottom = self._codes(patches)  # [N, 30, 30] each
        with self._lock:
            self._check_weights()
            slots, table = self._slots(top, bottom), self._table
        padded = torch.zeros(n, 31, 31, dtype=torch.int32)  # row and column 0: the padding, slot 0
        padded[:, 1:, 1:] = slots * 9
        # [N, 15, 15, 3, 3]: the 3 x 3 first-layer outputs each second-layer output sees
        windows = padded.as_strided((n, 15, 15, 3, 3), (31 * 31, 2 * 31, 2, 31, 1))
        rows = torch.empty(n, 15, 15, 3, 3, dtype=torch.int32)
        torch.add(windows, self._offsets, out=rows)
        second = nn.functional.embedding_bag(rows.view(-1, 9), table, mode="sum")  # [N * 225, 32]
        second = second.view(n, 15, 15, -1).permute(0, 3, 1, 2).relu_()  # the second bias is in the table
        out = self.encoder.conv[5](self.encoder.conv[4](second))
        return self.encoder.linear(out.flatten(1))

    # --- the tables -------------------------------------------------------------------------------

    def _reset(self) -> None:
        conv = self.encoder.conv
        self._w1 = conv[0].weight.detach().reshape(conv[0].out_channels, 25).T.contiguous()  # [25, 64]
        self._b1 = conv[0].bias.detach() if conv[0].bias is not None else torch.zeros(conv[0].out_channels)
        self._w2 = conv[2].weight.detach().reshape(conv[2].out_channels, conv[2].in_channels, 9)  # [32, 64, 9]
        self._b2 = conv[2].bias.detach() if conv[2].bias is not None else torch.zeros(conv[2].out_channels)
        self._table = torch.zeros(9, conv[2].out_channels)  # slot 0: the padding, zero
        self._offsets = torch.arange(9, dtype=torch.int32).view(3, 3)
        self._blocks = np.zeros(1 << 15, np.int32)  # top code -> its block of 1024 slots (0: none yet)
        self._slot_of = np.zeros(1 << 10, np.int32)  # block * 1024 + bottom code -> slot (0: unknown)
        self._weights_seen = [p.detach().clone() for p in self._tabled_parameters()]

    def _tabled_parameters(self) -> list[torch.Tensor]:
        return [p for layer in (self.encoder.conv[0], self.encoder.conv[2]) for p in layer.parameters()]

    def _check_weights(self) -> None:
        """Rebuild the tables if the weights they were built from changed (a cheap check: docs/performance.md)."""
        current = self._tabled_parameters()
        if len(current) != len(self._weights_seen) or not all(
                torch.equal(a, b) for a, b in zip(current, self._weights_seen)):
            self._reset()

    @staticmethod
    def _codes(patches: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The (top, bottom) codes of every first-layer window: cell (m, n) of a window is bit
        ``5 m + n`` of ``top`` for rows m < 3 and bit ``5 (m - 3) + n`` of ``bottom`` for the others.
        Two matmuls with powers of two (the zero padding drops out of them)."""
        columns = patches.to(torch.float32) @ _COLUMN_CODES  # [N, 60, 30]: each row's 5-cell window codes
        codes = (_ROW_CODES @ columns).to(torch.int32)  # [N, 60, 30]: top codes, then bottom codes
        return codes[:, :_HALF], codes[:, _HALF:]

    def _slots(self, top: torch.Tensor, bottom: torch.Tensor) -> torch.Tensor:
        """The table slot of each window's code, adding the codes not seen before."""
        top_np, bottom_np = top.numpy(), bottom.numpy()
        slots = self._slot_of[(self._blocks[top_np] << 10) | bottom_np]
        unknown = slots == 0
        if unknown.any():
            self._add(np.unique((top_np[unknown].astype(np.int64) << 10) | bottom_np[unknown]))
            slots = self._slot_of[(self._blocks[top_np] << 10) | bottom_np]
        return torch.from_numpy(slots)

    def _add(self, codes: np.ndarray) -> None:
        """Give each new code (top << 10 | bottom) a slot and its 9 table rows."""
        top, bottom = codes >> 10, codes & 1023
        fresh = np.unique(top[self._blocks[top] == 0])
        if len(fresh):
            blocks = len(self._slot_of) >> 10
            self._blocks[fresh] = np.arange(blocks, blocks + len(fresh))
            self._slot_of = np.concatenate([self._slot_of, np.zeros(len(fresh) << 10, np.int32)])
        first = len(self._table) // 9
        self._slot_of[(self._blocks[top].astype(np.int64) << 10) | bottom] = np.arange(first, first + len(codes))
        bits = np.concatenate([(top[:, None] >> np.arange(15)) & 1, (bottom[:, None] >> np.arange(10)) & 1], 1)
        first_layer = (torch.from_numpy(bits.astype(np.float32)) @ self._w1 + self._b1).relu_()  # [u, 64]
        rows = torch.einsum("uc,ocr->uro", first_layer, self._w2)  # [u, 9, 32]
        rows[:, 4] += self._b2  # the centre offset never reaches the padding: the bias, once
        self._table = torch.cat([self._table, rows.reshape(-1, rows.shape[-1])])


_CELLS = 60
_HALF = _CELLS // 2


def _code_matrices() -> tuple[torch.Tensor, torch.Tensor]:
    """[60, 30] and [60, 60] matrices that turn a patch into its window codes (:meth:`LookupGridEncoder._codes`).

    Window j of the first convolution covers cells 2 j - 2 ... 2 j + 2 (padding 2, stride 2); the
    cells beyond the patch are free and are left out."""
    columns = torch.zeros(_CELLS, _HALF)
    rows = torch.zeros(_CELLS, _CELLS)
    for j in range(_HALF):
        for k in range(5):
            cell = 2 * j + k - 2
            if 0 <= cell < _CELLS:
                columns[cell, j] = 2.0 ** k
                if k < 3:
                    rows[j, cell] = 32.0 ** k
                else:
                    rows[_HALF + j, cell] = 32.0 ** (k - 3)
    return columns, rows


_COLUMN_CODES, _ROW_CODES = _code_matrices()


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
