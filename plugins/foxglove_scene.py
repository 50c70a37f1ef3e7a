"""The stream as a Foxglove scene: the map, each pedestrian's recent track, and the predictions of the
pre-trained and the adapted model side by side, in an MCAP file and/or live over WebSocket.

Options (``scl stream`` and ``scl live``, contributed through ``scl_add_options``; the Python API's
``plugin_options`` / ``OnlineLearner(mcap=...)`` take the same keys):
``--mcap OUT.mcap`` writes the scene to a file (as ``OUT.mcap.partial`` while the
run goes, renamed when it ends, removed if it fails: never a half file);
``--foxglove-port P`` serves it live on 127.0.0.1 only (Foxglove app or web:
*Open connection*, ``ws://127.0.0.1:P``; subprotocol ``foxglove.sdk.v1``).
Without either option the plugin does nothing. ``scl stream --boundaries DETECTOR`` (task-free)
replays no frames to viewers: the options are refused when such a run starts.

Topics, each message stamped with its frame's stream time:

- ``/map`` (``foxglove.Grid``, frame ``map``): the occupancy map (1 = occupied),
  sent at the first frame and whenever the map changes;
- ``/pedestrians`` (``foxglove.SceneUpdate``): per pedestrian, entities
  ``ID/past`` (the last :data:`PAST_S` s of track, grey, with a sphere where it
  is now), ``ID/pretrained`` (blue) and ``ID/adapted`` (orange): the 3 s paths
  the two models predict from this frame on;
- ``/live_error`` (JSON): ``pretrained`` and ``adapted`` (each model's mean ADE,
  in m, of the predictions made 3 s ago, scored against where the pedestrians
  walked; null where none is complete), ``task`` (index) and ``boundary``
  (true at the first frame of a task): plot-able in a Plot panel.

The frames and the serving model come from ``scl_stream_frames``: in
``scl stream`` each task is replayed after it was learned (``adapted`` = the
model after that task); in the live learner every served frame (``adapted`` =
the serving model then). ``pretrained`` is the model the run started from. A
replay that would start before the previous one ended (two bags recorded at
the same times) is shifted to begin just after it, so times never go back.
"""
from __future__ import annotations

import json
import threading
from collections import deque
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from scl_framework.core.atomic import publish
from scl_framework.learning.hookspecs import hookimpl

PAST_S = 2.0
"""Seconds of each pedestrian's track drawn behind it."""
COLORS = {"past": (0.55, 0.55, 0.55, 1.0), "pretrained": (0.12, 0.47, 0.71, 1.0), "adapted": (1.0, 0.5, 0.05, 1.0)}
"""Line colours (r, g, b, a): grey track, blue pre-trained, orange adapted (the paper's figure)."""
LIVE_ERROR_SCHEMA = {
    "type": "object",
    "properties": {"time": {"type": "number"}, "pretrained": {"type": ["number", "null"]},
                   "adapted": {"type": ["number", "null"]}, "task": {"type": "integer"},
                   "boundary": {"type": "boolean"}},
}
FRAME_ID = "map"


def _ns(seconds: float) -> int:
    """Stream seconds -> ns, to the microsecond: a float of Unix seconds is exact to ~0.2 us only, and
    the frames lie on the 0.2 s grid."""
    return int(round(seconds * 1e6)) * 1000


class FoxgloveScene:
    """Writes/serves the scene (module docstring); inactive without ``mcap`` or ``foxglove_port``."""

    def __init__(self) -> None:
        self.mcap: Path | None = None
        self.port: int | None = None
        self._lock = threading.Lock()
        self._context = None
        self._writer = None
        self.server = None
        """The live server while a run plays (``server.port``: the port it listens on)."""
        self._channels: dict[str, Any] = {}
        self._pretrained = None
        self._reset_stream()

    def _reset_stream(self) -> None:
        self._serving: dict[str, Any] = {}
        self._key: tuple[int, int] | None = None
        self._shift = 0.0
        self._last_time: float | None = None
        self._map_id: int | None = None
        self._history: dict[int, deque] = {}
        self._hindsight = None  # a drivers.serving.Hindsight, made at the first frame

    @property
    def active(self) -> bool:
        return self.mcap is not None or self.port is not None

    # --- options and run --------------------------------------------------------------------

    @hookimpl
    def scl_add_options(self, parser, command: str) -> None:
        if command in ("stream", "live"):
            parser.add_argument("--mcap", help="write the stream as a Foxglove scene (map, tracks, pre-trained and "
                                "adapted predictions, live error) to this .mcap file")
            parser.add_argument("--foxglove-port", type=int,
                                help="serve the same scene live on ws://127.0.0.1:PORT (Foxglove app or web)")

    @hookimpl
    def scl_configure(self, options: Mapping[str, Any]) -> None:
        from scl_framework.core.errors import UserError

        mcap, port = options.get("mcap"), options.get("foxglove_port")
        if port is not None and not 0 <= int(port) <= 65535:
            raise UserError(f"--foxglove-port must be a port number (0-65535), got {port}")
        self.mcap = Path(mcap) if mcap else None
        self.port = int(port) if port is not None else None
        if self.mcap is not None and self.mcap.suffix != ".mcap":
            raise UserError(f"--mcap {self.mcap}: the file name must end in .mcap")

    @hookimpl(tryfirst=True)  # a refused run is refused before any tracker opens a record
    def scl_run_start(self, plays_frames: bool) -> None:
        if not self.active:
            return
        if not plays_frames:  # the task-free driver replays no frames
            from scl_framework.core.errors import UserError

            raise UserError("--mcap and --foxglove-port work with --boundaries files (and the live learner)")
        import foxglove
        from foxglove.channels import GridChannel, SceneUpdateChannel

        with self._lock:
            self._reset_stream()
            self._pretrained = None
            self._context = foxglove.Context()
            if self.port is not None:  # first: a port in use fails before any file is opened
                try:
                    self.server = foxglove.start_server(name="scl stream", host="127.0.0.1", port=self.port,
                                                        context=self._context)
                except Exception as exc:
                    from scl_framework.core.errors import UserError

                    raise UserError(f"--foxglove-port {self.port}: cannot serve on 127.0.0.1 ({exc})") from None
            if self.mcap is not None:
                self.mcap.parent.mkdir(parents=True, exist_ok=True)
                self._writer = foxglove.open_mcap(self._partial, allow_overwrite=True, context=self._context)
            self._channels = {
                "map": GridChannel("/map", context=self._context),
                "pedestrians": SceneUpdateChannel("/pedestrians", context=self._context),
                "live_error": foxglove.Channel("/live_error", message_encoding="json", context=self._context,
                                               schema=foxglove.Schema(name="scl.LiveError", encoding="jsonschema",
                                                                      data=json.dumps(LIVE_ERROR_SCHEMA).encode())),
            }

    @property
    def _partial(self) -> Path:
        return self.mcap.with_name(self.mcap.name + ".partial")

    @hookimpl
    def scl_run_end(self) -> None:
        self._finish(keep=True)

    @hookimpl
    def scl_run_failed(self) -> None:
        self._finish(keep=False)

    def _finish(self, keep: bool) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None
                if keep:
                    publish(self._partial, self.mcap)
                else:
                    self._partial.unlink(missing_ok=True)
            if self.server is not None:
                self.server.stop()
                self.server = None
            self._channels, self._context, self._pretrained = {}, None, None
            self._serving = {}

    @hookimpl
    def scl_report_lines(self, result: Mapping[str, Any]) -> list[str] | None:
        if self.mcap is not None and "tasks" in result:
            return [f"Foxglove scene {self.mcap} (open it in the Foxglove app or app.foxglove.dev)"]
        return None

    # --- the scene ----------------------------------------------------------------------------

    @hookimpl
    def scl_before_task(self, model) -> None:
        from scl_framework.drivers.serving import frozen_copy

        if self.active and self._pretrained is None:
            with self._lock:
                self._pretrained = frozen_copy(model)

    @hookimpl
    def scl_stream_frames(self, task, frames: Iterable, model) -> None:
        if not self.active or not self._channels:
            return
        from scl_framework.drivers.serving import StreamingPredictor, frozen_copy

        with self._lock:
            if self._pretrained is None:
                self._pretrained = frozen_copy(model)
            key = (task.index, id(model))
            boundary = key != self._key
            if boundary:  # a new task, or a new serving model: recurrent states start afresh
                self._serving = {"pretrained": StreamingPredictor(self._pretrained),
                                 "adapted": StreamingPredictor(model)}
                self._key = key
            first = True
            for frame in frames:
                if first and boundary:
                    self._start_replay(frame.time)
                self._frame(frame, task.index, boundary and first)
                first = False

    def _start_replay(self, time: float) -> None:
        """A replay that would go back in time is shifted to start two steps after the last frame
        (and its tracks drawn afresh); one that goes on in time keeps its own stamps."""
        from scl_framework.core.frame import DT

        if self._last_time is not None and time <= self._last_time:
            self._shift = self._last_time + 2 * DT - time
            self._history.clear()
            self._hindsight = None
        else:
            self._shift = 0.0

    def _frame(self, frame, task_index: int, boundary: bool) -> None:
        from scl_framework.core.frame import DT
        from scl_framework.drivers.serving import future_positions

        t = frame.time + self._shift
        stamp = _ns(t)
        self._last_time = t
        if frame.occupancy is not None and id(frame.occupancy) != self._map_id:
            self._map_id = id(frame.occupancy)
            self._channels["map"].log(_grid(frame.occupancy, stamp), log_time=stamp)
        ids = [int(i) for i in frame.ids]
        positions = np.asarray(frame.positions, np.float64)
        for agent in list(self._history):
            if agent not in ids:
                del self._history[agent]
        for agent, position in zip(ids, positions):
            self._history.setdefault(agent, deque(maxlen=round(PAST_S / DT) + 1)).append(position)
        futures: dict[str, dict[int, np.ndarray]] = {}
        for name, predictor in self._serving.items():
            if ids:
                futures[name] = dict(zip(ids, future_positions(positions, predictor(frame).double().numpy())))
            else:
                predictor.reset()
                futures[name] = {}
        self._channels["pedestrians"].log(_scene(ids, positions, self._history, futures, stamp), log_time=stamp)
        errors = self._hindsight_errors(t, dict(zip(ids, positions)), futures)
        self._channels["live_error"].log({"time": t, **errors, "task": int(task_index), "boundary": bool(boundary)},
                                         log_time=stamp)

    def _hindsight_errors(self, t: float, seen: dict[int, np.ndarray], futures: dict[str, dict[int, np.ndarray]]
                          ) -> dict[str, float | None]:
        """Each model's mean ADE of the predictions made t_pred ago, against the positions seen since."""
        from scl_framework.drivers.serving import Hindsight

        if self._hindsight is None:
            self._hindsight = Hindsight(15)
        self._hindsight.horizon = next((len(f) for p in futures.values() for f in p.values()), 15)
        scores = self._hindsight.score(t, seen) or {}
        self._hindsight.add(t, seen, futures)
        out: dict[str, float | None] = {"pretrained": None, "adapted": None}
        out.update({name: float(np.mean(errors)) if len(errors) else None for name, errors in scores.items()})
        return out


def _grid(occupancy, stamp: int):
    from foxglove.messages import (Grid, PackedElementField, PackedElementFieldNumericType, Pose, Quaternion,
                                   Timestamp, Vector2, Vector3)

    rows, cols = occupancy.shape
    x0, y0 = occupancy.origin
    return Grid(timestamp=Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000), frame_id=FRAME_ID,
                pose=Pose(position=Vector3(x=x0, y=y0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                column_count=cols, cell_size=Vector2(x=occupancy.resolution, y=occupancy.resolution),
                row_stride=cols, cell_stride=1,
                fields=[PackedElementField(name="occupied", offset=0, type=PackedElementFieldNumericType.Uint8)],
                data=np.ascontiguousarray(occupancy.occupied, dtype=np.uint8).tobytes())


def _scene(ids, positions: np.ndarray, history: Mapping[int, deque], futures: Mapping[str, Mapping[int, np.ndarray]],
           stamp: int):
    from foxglove.messages import (Color, LinePrimitive, Point3, Pose, Quaternion, SceneEntity, SceneEntityDeletion,
                                   SceneEntityDeletionType, SceneUpdate, SpherePrimitive, Timestamp, Vector3)

    when = Timestamp(stamp // 1_000_000_000, stamp % 1_000_000_000)
    identity = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

    def line(points: np.ndarray, kind: str) -> Any:
        return LinePrimitive(thickness=0.06, points=[Point3(x=float(x), y=float(y), z=0.05) for x, y in points],
                             color=Color(**dict(zip("rgba", COLORS[kind]))))

    entities = []
    for agent, position in zip(ids, positions):
        sphere = SpherePrimitive(pose=Pose(position=Vector3(x=float(position[0]), y=float(position[1]), z=0.2),
                                           orientation=identity),
                                 size=Vector3(x=0.4, y=0.4, z=0.4), color=Color(**dict(zip("rgba", COLORS["past"]))))
        entities.append(SceneEntity(timestamp=when, frame_id=FRAME_ID, id=f"{agent}/past", spheres=[sphere],
                                    lines=[line(np.stack(list(history[agent])), "past")]))
        for kind, paths in futures.items():
            if agent in paths:
                path = np.concatenate([position[None], paths[agent]], 0)
                entities.append(SceneEntity(timestamp=when, frame_id=FRAME_ID, id=f"{agent}/{kind}",
                                            lines=[line(path, kind)]))
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=when, type=SceneEntityDeletionType.All)],
                       entities=entities)

