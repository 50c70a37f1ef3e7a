"""``scl stream --boundaries DETECTOR``: the files back to back as one stream, a detector ends the tasks."""
from __future__ import annotations

from scl_framework.cli.commands._common import print_run_summary, write_json
from scl_framework.cli.commands._recorded import checkpoint_path, recorded_stream, stream_config, with_ingest
from scl_framework.cli.commands.run import compute_line
from scl_framework.cli.options import command_plugins
from scl_framework.core.config import RunConfig


def run_task_free_stream(args) -> int:
    """Build the detector (one-line error for a bad ``--boundaries``), the environments, run, report."""
    from scl_framework.drivers.session import SessionSpec
    from scl_framework.drivers.task_free import TaskFreeSpec, run_task_free
    from scl_framework.learning.boundary_factory import DEFAULT_MAX_TASK_S, DEFAULT_MIN_TASK_S, build_detector

    config_task_length = args.task_length
    min_task = DEFAULT_MIN_TASK_S if args.min_task_length is None else args.min_task_length
    max_task = DEFAULT_MAX_TASK_S if args.max_task_length is None else args.max_task_length
    # the detector first: a bad --boundaries fails before any file is read
    probe = RunConfig.resolve(args.config, predictor=args.predictor, strategy=args.strategy, tasks=["stream"],
                              seed=args.seed, budget=args.budget, task_length=config_task_length)
    detector = build_detector(args.boundaries, {"task_length": probe.task_length}, None, min_task, max_task)
    segments, ingest = recorded_stream(args, None)
    config = stream_config(args, segments, probe.task_length, "{}", "a longer file or --val-fraction")
    adapt_every = 30.0 if args.adapt_every is None else args.adapt_every
    checkpoint = checkpoint_path(args, config, args.boundaries, adapt_every, min_task, max_task)
    outcome = run_task_free(config, segments, detector, TaskFreeSpec(args.boundaries, adapt_every, serve=args.serve),
                            spec=SessionSpec(command_plugins(args), checkpoint=checkpoint, resume=args.resume))
    result = with_ingest(outcome.result, ingest)
    write_json(args.json_out, result)
    if args.plot:
        from scl_framework.experiments.boundary_plot import plot_boundaries

        plot_boundaries(outcome.signal, result["true_boundaries"], args.plot,
                        title=f"{args.boundaries}: {config.strategy}, {config.predictor}",
                        onsets=result["boundary_onsets"])
    scores = result["boundary_scores"]
    delays = ", ".join("missed" if d is None else f"{d:.1f} s" for d in scores["delays_s"]) or "-"
    lines = [f"boundaries ({args.boundaries}): detected {result['boundaries']}  tasks ended at "
             f"{result['boundary_onsets']}  true {result['true_boundaries']}",
             f"delays {delays}; missed {scores['missed']}, false alarms {scores['false_alarms']} "
             f"({scores['false_alarms_per_hour']:.1f}/h)   bwt {result['bwt']:+.3f} m   fwt {result['fwt']:+.3f} m"]
    if "serving" in result:
        lines.append("served " + ", then ".join(f"{s['model']} from {s['time']:.1f} s" for s in result["serving"]))
    extra = [line for line in (compute_line(result), *lines, f"figure {args.plot}" if args.plot else "",
                               f"checkpoint {checkpoint}") if line]
    print_run_summary(result, outcome.report, "\n".join(extra))
    return 0
