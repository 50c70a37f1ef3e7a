"""One frame of a Foxglove scene file (``scl stream --mcap``) drawn with matplotlib, for documents.

``python -m scl_framework.experiments.scene_figure SCENE.mcap [--frame K] [--out PNG]`` draws the
map (``/map``) and the ``/pedestrians`` update of frame K (default: the middle one): each track's
last 2 s in grey, the pre-trained model's prediction in blue and the adapted model's in orange, the
colours of the scene. It reads the file with the ``mcap`` reader (the ``test`` extra) and decodes
the foxglove protobuf messages with the schemas the file carries.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from scl_framework.core.atomic import save_figure

COLORS = {"past": "0.55", "pretrained": "#1f77b4", "adapted": "#ff7f0e"}


def _decoder(schema):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def read_topic(path: str | Path, topic: str) -> list[tuple[int, object]]:
    """(log time ns, decoded message) of every protobuf message on ``topic``, in time order."""
    from mcap.reader import make_reader

    out, classes = [], {}
    with open(path, "rb") as handle:
        for schema, _, message in make_reader(handle).iter_messages(topics=[topic], log_time_order=True):
            classes.setdefault(schema.id, _decoder(schema))
            out.append((message.log_time, classes[schema.id].FromString(message.data)))
    return out


def draw(path: str | Path, out: str | Path, frame: int | None = None, margin: float = 2.0) -> Path:
    """Draw frame ``frame`` of the scene file ``path`` to ``out`` (PNG); returns ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    updates = read_topic(path, "/pedestrians")
    grids = read_topic(path, "/map")
    if not updates:
        raise SystemExit(f"{path}: no /pedestrians messages")
    index = len(updates) // 2 if frame is None else frame
    stamp, update = updates[index]
    fig, ax = plt.subplots(figsize=(7.2, 5.0), dpi=110)
    extent = None
    if grids:
        grid = [g for t, g in grids if t <= stamp][-1] if any(t <= stamp for t, _ in grids) else grids[0][1]
        rows = len(grid.data) // grid.column_count
        cells = np.frombuffer(grid.data, np.uint8).reshape(rows, grid.column_count)
        x0, y0, size = grid.pose.position.x, grid.pose.position.y, grid.cell_size.x
        extent = (x0, x0 + grid.column_count * size, y0, y0 + rows * size)
        ax.imshow(cells, origin="lower", cmap="Greys", vmin=0, vmax=1.6, extent=extent)
    drawn = []
    for entity in update.entities:
        kind = entity.id.rsplit("/", 1)[-1]
        for line in entity.lines:
            xy = np.array([[p.x, p.y] for p in line.points])
            drawn.append(xy)
            ax.plot(xy[:, 0], xy[:, 1], color=COLORS.get(kind, "k"), lw=2.2 if kind != "past" else 1.6,
                    label=kind if kind not in ax.get_legend_handles_labels()[1] else None)
        for sphere in entity.spheres:
            ax.plot(sphere.pose.position.x, sphere.pose.position.y, "o", color="0.25", ms=6)
    if extent is not None:  # the whole map
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
    elif drawn:
        points = np.concatenate(drawn)
        low, high = points.min(0) - margin, points.max(0) + margin
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
    names = {"past": "last 2 s of track", "pretrained": "pre-trained model, 3 s", "adapted": "adapted model, 3 s"}
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles, [names.get(label, label) for label in labels], loc="upper right", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, map frame)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{Path(path).name}: frame {index} of {len(updates)}, t = {stamp * 1e-9:.1f} s", fontsize=9)
    fig.tight_layout()
    out = save_figure(fig, out)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", help="an .mcap file written by scl stream --mcap")
    parser.add_argument("--frame", type=int, help="which /pedestrians update (default: the middle one)")
    parser.add_argument("--out", default="scene.png", help="the PNG to write (default scene.png)")
    args = parser.parse_args(argv)
    print(draw(args.scene, args.out, args.frame))


if __name__ == "__main__":
    main()
