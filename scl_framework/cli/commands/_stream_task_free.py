"""``scl stream --boundaries DETECTOR``: the files back to back as one stream, a detector ends the tasks."""
from __future__ import annotations

from scl_framework.cli.commands._common import plugin_options, print_run_summary, write_json
from scl_framework.cli.commands.run import compute_line
from scl_framework.core.config import RunConfig
from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT


def run_task_free_stream(args) -> int:
    """Build the detector (one-line error for a bad ``--boundaries``), the environments, run, report."""
    from scl_framework.drivers.task_free import run_task_free
    from scl_framework.learning.boundary_factory import DEFAULT_MAX_TASK_S, DEFAULT_MIN_TASK_S, build_detector
    from scl_framework.sources.tasks import task_labels

    if args.resume:
        raise UserError("--resume works with --boundaries files only (a task-free stream is not checkpointed)")
    config_task_length = args.task_length
    min_task = DEFAULT_MIN_TASK_S if args.min_task_length is None else args.min_task_length
    max_task = DEFAULT_MAX_TASK_S if args.max_task_length is None else args.max_task_length
    # the detector first: a bad --boundaries fails before any file is read
    probe = RunConfig.resolve(args.config, predictor=args.predictor, strategy=args.strategy, tasks=["stream"],
                              seed=args.seed, budget=args.budget, task_length=config_task_length)
    detector = build_detector(args.boundaries, {"task_length": probe.task_length}, None, min_task, max_task)
    from scl_framework.cli.commands.stream import recorded_stream

    segments, ingest = recorded_stream(args, None)
    labels = task_labels(segments)
    config = RunConfig.resolve(
        args.config, predictor=args.predictor, strategy=args.strategy, tasks=labels, seed=args.seed,
        budget=args.budget, device=args.device, precision=args.precision,
        train={"eval_every": args.eval_every, "eval_sets": args.eval_sets}, task_length=probe.task_length,
    )
    window_s = (config.t_tbptt + config.t_pred) * DT
    for label, task in zip(labels, segments):
        held_out = sum(1 for _ in task.val_frames()) * DT
        if held_out < window_s:
            raise UserError(f"{label}: its validation part is {held_out:.1f} s, shorter than one {window_s:.0f} s "
                            "example; use a longer file or --val-fraction")
    adapt_every = 30.0 if args.adapt_every is None else args.adapt_every
    outcome = run_task_free(config, segments, detector, args.boundaries, adapt_every,
                            plugin_options=plugin_options(args))
    result = outcome.result
    result["data_stats"] = {**result.get("data_stats", {}), **{f"{k}/ingest": v for k, v in ingest.items()}}
    write_json(args.json_out, result)
    if args.plot:
        from scl_framework.experiments.boundary_plot import plot_boundaries

        plot_boundaries(outcome.signal, result["true_boundaries"], args.plot,
                        title=f"{args.boundaries}: {config.strategy}, {config.predictor}")
    scores = result["boundary_scores"]
    delays = ", ".join("missed" if d is None else f"{d:.1f} s" for d in scores["delays_s"]) or "-"
    lines = [f"boundaries ({args.boundaries}): detected {result['boundaries']}  true {result['true_boundaries']}",
             f"delays {delays}; missed {scores['missed']}, false alarms {scores['false_alarms']} "
             f"({scores['false_alarms_per_hour']:.1f}/h)   bwt {result['bwt']:+.3f} m   fwt {result['fwt']:+.3f} m"]
    extra = [line for line in (compute_line(result), *lines, f"figure {args.plot}" if args.plot else "") if line]
    print_run_summary(result, outcome.report, "\n".join(extra))
    return 0
