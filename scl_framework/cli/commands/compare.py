"""``scl compare``: a table of past runs from the MLflow store, filtered by experiment/strategy/predictor,
or grouped (``--group-by predictor``)."""
from __future__ import annotations

from scl_framework.cli.commands._common import write_json


def register(subparsers) -> None:
    parser = subparsers.add_parser("compare", help="table of past runs from the MLflow store")
    from scl_framework.plugins.mlflow_tracking import DEFAULT_TRACKING_URI

    parser.add_argument("--tracking-uri", default=DEFAULT_TRACKING_URI,
                        help=f"MLflow tracking URI (default: {DEFAULT_TRACKING_URI} in the working directory)")
    parser.add_argument("--experiment", help="only this experiment (default: all)")
    parser.add_argument("--strategy", help="only runs of this strategy")
    parser.add_argument("--predictor", help="only runs of this predictor")
    parser.add_argument("--group-by", choices=("predictor", "strategy", "tasks", "experiment"),
                        help="one row per predictor (strategy, ...): runs and mean metrics")
    parser.add_argument("--limit", type=int, default=100, help="at most this many runs, newest first (default 100)")
    parser.add_argument("--json", dest="json_out", help="also write the runs as JSON here")
    parser.set_defaults(func=run)


def run(args) -> int:
    from scl_framework.experiments.compare import format_groups, format_runs, group_runs, list_runs

    runs = list_runs(args.tracking_uri, args.experiment, args.strategy, args.predictor, args.limit)
    if args.group_by:
        groups = group_runs(runs, args.group_by)
        write_json(args.json_out, {"runs": runs, "groups": groups})
        print(format_groups(groups, args.group_by))
        return 0
    write_json(args.json_out, {"runs": runs})
    print(format_runs(runs))
    return 0
