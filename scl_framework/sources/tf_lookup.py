"""A small TF buffer: the ``/tf`` and ``/tf_static`` transforms of a bag, looked up at any stamps.

rosbags reads bags but has no TF buffer, and tf2 needs ROS. This is the part of
tf2 a recorded tracker needs: transforms form a tree of frames (each edge
``parent -> child`` maps child coordinates into the parent's); a dynamic edge is
interpolated between its two samples around each stamp (translation linearly,
rotation by slerp), a static edge holds at all times. As in tf2, a stamp outside
a dynamic edge's samples (no extrapolation) or two frames without a path
between them is an error naming both frames and the stamp.

Lookups are vectorised over many stamps at once: one bag's tracks are
transformed in a few numpy calls per frame pair, not per message.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scl_framework.core.errors import DataError

_TOL = 1e-6
"""Seconds by which a stamp may lie outside an edge's samples (float rounding of ns stamps)."""


def _quat_apply(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate the [N, 3] vectors ``v`` by the [N, 4] unit quaternions ``q`` (x, y, z, w)."""
    u, w = q[:, :3], q[:, 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _quat_conj(q: np.ndarray) -> np.ndarray:
    return np.concatenate([-q[:, :3], q[:, 3:]], axis=1)


def _slerp(q0: np.ndarray, q1: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Spherical interpolation of [N, 4] unit quaternions at fractions ``a`` [N]."""
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot).clip(max=1.0)
    theta = np.arccos(dot)
    small = theta < 1e-9
    sin = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / sin)
    w1 = np.where(small, a, np.sin(a * theta) / sin)
    out = w0[:, None] * q0 + w1[:, None] * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


@dataclass
class _Edge:
    """The samples of one ``parent -> child`` transform."""

    static: bool
    times: list[float] = field(default_factory=list)
    translations: list[tuple[float, float, float]] = field(default_factory=list)
    rotations: list[tuple[float, float, float, float]] = field(default_factory=list)
    _arrays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._arrays is None:
            order = np.argsort(np.asarray(self.times), kind="stable")
            rot = np.asarray(self.rotations, np.float64)[order]
            rot /= np.linalg.norm(rot, axis=1, keepdims=True)
            self._arrays = (np.asarray(self.times, np.float64)[order],
                            np.asarray(self.translations, np.float64)[order], rot)
        return self._arrays

    def at(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(translations [N, 3], rotations [N, 4], inside [N]) at ``stamps``, held at the ends outside
        the samples (``inside`` says where a stamp lies within them)."""
        times, trans, rot = self.arrays()
        n = len(stamps)
        if self.static or len(times) == 1:
            inside = np.ones(n, bool) if self.static else np.abs(stamps - times[0]) <= _TOL
            return np.repeat(trans[-1:], n, 0), np.repeat(rot[-1:], n, 0), inside
        inside = (stamps >= times[0] - _TOL) & (stamps <= times[-1] + _TOL)
        t = stamps.clip(times[0], times[-1])  # outside: held at the ends, and flagged
        j = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        span = times[j + 1] - times[j]
        a = np.where(span > 0, (t - times[j]) / np.where(span > 0, span, 1.0), 0.0).clip(0.0, 1.0)
        return (trans[j] * (1 - a)[:, None] + trans[j + 1] * a[:, None], _slerp(rot[j], rot[j + 1], a), inside)


class TransformBuffer:
    """The transforms of one bag (see module docstring); ``name`` is used in error messages."""

    def __init__(self, name: str = "bag", epoch: float = 0.0) -> None:
        self.name = name
        self.epoch = epoch
        """Seconds added to stamps in error messages (stamps are kept relative to it: float
        Unix seconds resolve only ~0.2 us, too coarse to differentiate a moving transform)."""
        self._edges: dict[tuple[str, str], _Edge] = {}
        self._parent: dict[str, str] = {}

    def add(self, parent: str, child: str, stamp: float, translation: tuple[float, float, float],
            rotation: tuple[float, float, float, float], static: bool = False) -> None:
        """One transform sample (a ``geometry_msgs/TransformStamped``); frame names without a leading ``/``."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        key = (parent, child)
        edge = self._edges.get(key)
        if edge is None:
            edge = self._edges[key] = _Edge(static)
            self._parent[child] = parent
        edge.static = edge.static or static
        edge.times.append(stamp)
        edge.translations.append(translation)
        edge.rotations.append(rotation)
        edge._arrays = None

    @property
    def frames(self) -> set[str]:
        return set(self._parent) | set(self._parent.values())

    def _chain(self, frame: str) -> list[str]:
        chain, seen = [frame], {frame}
        while chain[-1] in self._parent:
            nxt = self._parent[chain[-1]]
            if nxt in seen:
                break
            chain.append(nxt)
            seen.add(nxt)
        return chain

    def _path(self, target: str, source: str) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
        """(edges up from ``source`` to the common ancestor, edges down from it to ``target``)."""
        up, down = self._chain(source), self._chain(target)
        common = next((f for f in up if f in set(down)), None)
        if common is None:
            known = ", ".join(sorted(self.frames)) or "none"
            raise DataError(f"{self.name}: no transform from frame '{source}' to frame '{target}' "
                            f"(frames in /tf and /tf_static: {known})")
        ups = [(self._parent[f], f) for f in up[:up.index(common)]]
        downs = [(self._parent[f], f) for f in down[:down.index(common)]]
        return ups, downs

    def transform_points(self, target: str, source: str, stamps: np.ndarray, points: np.ndarray,
                         velocities: np.ndarray | None = None, h: float = 1e-3
                         ) -> tuple[np.ndarray, np.ndarray | None]:
        """[N, 3] ``points`` (and velocities) in ``source`` at ``stamps`` [N] -> ``target``.

        Velocities are differentiated through the moving transform (central difference over
        +-``h`` seconds, with the transform held at its ends), so a frame that moves adds
        its own motion, as a tracker fixed in ``odom`` seen from ``map`` needs."""
        target, source = target.lstrip("/"), source.lstrip("/")
        stamps = np.asarray(stamps, np.float64)
        points = np.asarray(points, np.float64)
        if target == source or len(stamps) == 0:
            return points.copy(), None if velocities is None else np.asarray(velocities, np.float64).copy()
        ups, downs = self._path(target, source)
        out = self._apply(ups, downs, stamps, points, strict=True, names=(source, target))
        if velocities is None:
            return out, None
        v = np.asarray(velocities, np.float64)
        ahead = self._apply(ups, downs, stamps + h, points + v * h, strict=False)
        behind = self._apply(ups, downs, stamps - h, points - v * h, strict=False)
        # at the end of a transform's samples (a live buffer's newest), a one-sided difference: the
        # central one would see the transform held there and halve the frame's own motion
        after, before = self._inside(ups, downs, stamps + h), self._inside(ups, downs, stamps - h)
        one_sided = after ^ before  # neither: held at both ends, as before
        ahead = np.where((one_sided & ~after)[:, None], out, ahead)
        behind = np.where((one_sided & ~before)[:, None], out, behind)
        return out, (ahead - behind) / np.where(one_sided, h, 2 * h)[:, None]

    def _inside(self, ups, downs, stamps: np.ndarray) -> np.ndarray:
        inside = np.ones(len(stamps), bool)
        for key in (*ups, *downs):
            inside &= self._edges[key].at(stamps)[2]
        return inside

    def forget_before(self, stamp: float) -> None:
        """Drop the samples of moving transforms older than ``stamp``, each keeping the last one
        before it: a live buffer stays bounded (tf2 keeps 10 s)."""
        for edge in self._edges.values():
            if edge.static or len(edge.times) < 2:
                continue
            times, trans, rot = edge.arrays()
            first = max(0, int(np.searchsorted(times, stamp, side="right")) - 1)
            if first:
                edge.times, edge._arrays = times[first:].tolist(), None
                edge.translations = [tuple(t) for t in trans[first:].tolist()]
                edge.rotations = [tuple(r) for r in rot[first:].tolist()]

    def clear(self) -> None:
        """Forget every transform (time went back: a bag that loops, as tf2 clears its buffer)."""
        self._edges.clear()
        self._parent.clear()

    def _apply(self, ups, downs, stamps: np.ndarray, points: np.ndarray, strict: bool,
               names: tuple[str, str] = ("", "")) -> np.ndarray:
        p = points
        for key in ups:  # child -> parent: R p + t
            trans, rot, inside = self._edges[key].at(stamps)
            if strict:
                self._check(key, stamps, inside, names)
            p = _quat_apply(rot, p) + trans
        for key in reversed(downs):  # parent -> child: R^-1 (p - t)
            trans, rot, inside = self._edges[key].at(stamps)
            if strict:
                self._check(key, stamps, inside, names)
            p = _quat_apply(_quat_conj(rot), p - trans)
        return p

    def _check(self, key: tuple[str, str], stamps: np.ndarray, inside: np.ndarray, names: tuple[str, str]) -> None:
        if not inside.all():
            stamp = float(stamps[np.flatnonzero(~inside)[0]]) + self.epoch
            times = self._edges[key].arrays()[0] + self.epoch
            raise DataError(f"{self.name}: no transform from frame '{names[0]}' to frame '{names[1]}' at stamp "
                            f"{stamp:.9f} (the transform {key[0]} -> {key[1]} is known from {times[0]:.9f} "
                            f"to {times[-1]:.9f})")


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """The rotation about z of a quaternion (the yaw of a planar pose)."""
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))

