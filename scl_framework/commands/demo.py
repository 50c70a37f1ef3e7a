"""``scl demo``: the quick reproduction on the embedded defaults (``scl reproduce --quick``)."""
from __future__ import annotations

from pathlib import Path

from scl_framework.commands.reproduce import add_reproduce_args, job_from_args


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="a quick reproduction of the paper's table (~10 min on 2 cores)")
    add_reproduce_args(parser, out="demo")
    parser.set_defaults(func=run, quick=True)


def run(args) -> int:
    from scl_framework.experiments.reproduce import reproduce

    args.quick = True
    data = reproduce(job_from_args(args))
    if args.json_out:
        from scl_framework.commands._common import write_json

        write_json(args.json_out, data)
    print((Path(args.out) / "table.md").read_text())
    print(f"figures and tables in {args.out}/ ({data['wall_s']:.0f} s)")
    print(f"MLflow: parent run {data['mlflow_parent_run_id']} with one nested run per cell, experiment "
          f"'{data['experiment']}' in {data['tracking_uri']}")
    print(f"  browse: mlflow ui --backend-store-uri {data['tracking_uri']}   or: scl compare "
          f"--tracking-uri {data['tracking_uri']} --experiment {data['experiment']}")
    return 0
