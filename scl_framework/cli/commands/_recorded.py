"""What ``scl stream`` reads and runs on, with or without a detector: the recorded files, the run's
configuration and its checkpoint file."""
from __future__ import annotations

from pathlib import Path

from scl_framework.cli.commands._common import split_names
from scl_framework.core.config import RunConfig
from scl_framework.core.errors import UserError


def recorded_stream(args, task_length: float | None):
    """(tasks, ingestion counts) of ``--tracks`` CSV files or ``--bag`` bags (exactly one of them)."""
    from scl_framework.sources.recorded import parse_columns, recorded_tasks

    if bool(args.bag) == bool(args.tracks):
        raise UserError("give --tracks (CSV files) or --bag (ROS bags), one of them")
    if args.bag:
        given = [f for f, v in (("--maps", args.maps), ("--columns", args.columns)) if v]
        if given or args.time_unit != "s":
            raise UserError(f"{(given or ['--time-unit'])[0]} is for --tracks; a bag carries its map and stamps")
        from scl_framework.sources.bag import bag_tasks

        return bag_tasks(split_names(args.bag), args.tracks_topic, args.map_topic, task_length, args.val_fraction,
                         args.val_stride)
    if args.tracks_topic or args.map_topic:
        raise UserError("--tracks-topic and --map-topic are for --bag")
    return recorded_tasks(split_names(args.tracks), split_names(args.maps), parse_columns(args.columns),
                          args.time_unit, task_length, args.val_fraction, args.val_stride)


def checkpoint_path(args, config, *extra) -> Path:
    """The run's checkpoint file, named by what the run is (configuration, input files and how they
    are read, and ``extra``), so that ``--resume`` finds the right one."""
    from scl_framework.drivers.session import fingerprint

    files = split_names(args.bag if args.bag else args.tracks) or []
    identity = [[str(Path(t).resolve()) for t in files], args.maps, args.columns, args.time_unit, args.val_fraction,
                args.val_stride] + ([args.tracks_topic, args.map_topic] if args.bag else []) + list(extra)
    return Path(args.checkpoint_dir) / f"stream-{fingerprint(config.flat(), identity)}.pt"


def stream_config(args, tasks, task_length: float, name: str, longer: str) -> RunConfig:
    """The run's configuration for ``tasks`` (the file and the flags), with a one-line error for a task
    whose held-out part is shorter than one example (``name``: how the error names it; ``longer``:
    what to change)."""
    from scl_framework.core.frame import DT
    from scl_framework.sources.tasks import task_labels

    labels = task_labels(tasks)
    config = RunConfig.resolve(
        args.config, predictor=args.predictor, strategy=args.strategy, tasks=labels, seed=args.seed,
        budget=args.budget, device=args.device, precision=args.precision,
        train={"eval_every": args.eval_every, "eval_sets": args.eval_sets}, task_length=task_length,
    )
    window_s = (config.t_tbptt + config.t_pred) * DT
    for label, task in zip(labels, tasks):
        held_out = sum(1 for _ in task.val_frames()) * DT
        if held_out < window_s:
            raise UserError(f"{name.format(label)}: its validation part is {held_out:.1f} s, shorter than one "
                            f"{window_s:.0f} s example; use {longer}")
    return config


def with_ingest(result: dict, ingest: dict) -> dict:
    """``result`` with the input files' ingestion counts in its ``data_stats`` (``<file>/ingest``)."""
    result["data_stats"] = {**result.get("data_stats", {}), **{f"{k}/ingest": v for k, v in ingest.items()}}
    return result

