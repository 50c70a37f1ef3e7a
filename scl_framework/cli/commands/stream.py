"""``scl stream``: continual learning on recorded tracker output, resumable after a crash."""
from __future__ import annotations

from scl_framework.cli.commands._common import print_run_summary, write_json
from scl_framework.cli.commands._recorded import checkpoint_path, recorded_stream, stream_config, with_ingest
from scl_framework.cli.commands.run import compute_line
from scl_framework.cli.options import (add_compute_args, add_eval_args, add_json_arg, add_learner_args,
                                       add_plugin_options, command_plugins)
from scl_framework.core.errors import UserError


def register(subparsers) -> None:
    parser = subparsers.add_parser("stream", help="continual learning on recorded tracker CSV files or ROS bags")
    parser.add_argument("--tracks", help="comma-separated tracker CSV files (one task each)")
    parser.add_argument("--bag", help="comma-separated ROS bags in place of --tracks/--maps (one task each; "
                        ".bag, ROS 2 bag folder, .db3 or .mcap)")
    parser.add_argument("--tracks-topic", help="with --bag: the tracker topic (default: the one of a supported type)")
    parser.add_argument("--map-topic", help="with --bag: the OccupancyGrid topic (default: the one, or /map)")
    parser.add_argument("--maps", help="comma-separated ROS map YAML files: one per tracks file, or one for all")
    parser.add_argument("--columns", help="column mapping time=COL,id=COL,x=COL,y=COL[,vx=COL,vy=COL]")
    parser.add_argument("--time-unit", default="s", choices=["s", "ms"], help="unit of the time column")
    parser.add_argument("--serve", choices=["adapted", "best"], default="adapted",
                        help="with a detector: adapted (default, the paper's protocol: the adapted model serves and is "
                             "scored) or best (also score the pre-trained model and constant velocity live and record "
                             "which a robot would serve: the result's serving, docs/serving.md); the matrices stay "
                             "the adapted model's")
    parser.add_argument("--plot", help="with a detector: draw its signal, detections (shaded back to the onsets where "
                        "the tasks ended) and true boundaries to this PNG")
    add_learner_flags(parser, "stream", "files (default: each file is a task), ")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.core import numerics
    from scl_framework.core.frame import DT
    from scl_framework.drivers.sequence import run_sequence

    numerics.prepare(args.device, args.precision)  # before anything computes; one-line errors
    if args.boundaries != "files":
        from scl_framework.cli.commands._stream_task_free import run_task_free_stream

        return run_task_free_stream(args)
    given = [flag for flag, value in (("--min-task-length", args.min_task_length), ("--max-task-length",
             args.max_task_length), ("--adapt-every", args.adapt_every), ("--plot", args.plot),
             ("--serve best", args.serve if args.serve == "best" else None)) if value is not None]
    if given:
        raise UserError(f"{given[0]} needs a boundary detector (--boundaries fixed, error-drift, ...), not files")
    tasks, ingest = recorded_stream(args, args.task_length)
    spans = [sum(1 for _ in task.train_frames()) * DT / (1 - args.val_fraction) for task in tasks]
    config = stream_config(args, tasks, args.task_length or round(sum(spans) / len(spans), 3),
                           "task {}", "a longer --task-length or --val-fraction")
    checkpoint = checkpoint_path(args, config)
    outcome = run_sequence(config, tasks, checkpoint=checkpoint, resume=args.resume,
                           plugins=command_plugins(args))
    result = with_ingest(outcome.result, ingest)
    write_json(args.json_out, result)
    extra = [line for line in (compute_line(result), f"checkpoint {checkpoint}") if line]
    print_run_summary(result, outcome.report, "\n".join(extra))
    return 0


def add_learner_flags(parser, command: str, files: str = "") -> None:
    """The learner's flags of ``scl stream`` and ``scl live`` (``command``): what learns, who ends a
    task and when it adapts, the held-out part, checkpoints, the result, device, evaluation and the
    plugins' flags. ``files``: the ``--boundaries`` choice only ``scl stream`` has, and its default."""
    parser.add_argument("--task-length", type=float, help="seconds a task lasts with --boundaries fixed (default 200; "
                        "scl stream: with files, cut each file into tasks of this many seconds)")
    parser.add_argument("--boundaries", default="files" if files else "fixed",
                        help=f"who ends a task: {files}fixed (every --task-length s{'' if files else ', the default'}), "
                             "error-drift, map-change, input-shift, any NAME|NAME (e.g. error-drift|input-shift), or "
                             "another installed detector" + ("; with anything but files the files play back to back as "
                                                              "one stream" if files else "") + " (docs/boundaries.md)")
    parser.add_argument("--min-task-length", type=float, help="seconds a detected task lasts at least (default 20)")
    parser.add_argument("--max-task-length", type=float, help="seconds after which a task ends whatever the "
                        "detector says (default 600)")
    parser.add_argument("--adapt-every", type=float,
                        help="with a detector: adapt without consolidating every this many seconds inside a task "
                             "(default 30; 0: only at boundaries)")
    parser.add_argument("--val-fraction", type=float, default=0.2,
                        help="last fraction of each task's time span held out for validation (default 0.2)")
    parser.add_argument("--val-stride", type=float, default=1.0,
                        help="seconds between the starts of a track's validation windows, all kept (default 1)")
    add_learner_args(parser)
    add_json_arg(parser)
    parser.add_argument("--checkpoint-dir", default=".scl-checkpoints",
                        help="where the checkpoints go (default .scl-checkpoints)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from the checkpoint of the same run, if there is one")
    add_compute_args(parser)
    add_eval_args(parser)
    add_plugin_options(parser, command)
