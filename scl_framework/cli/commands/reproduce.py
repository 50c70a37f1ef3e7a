"""``scl reproduce``: the paper's simulation table, significance tests and figures."""
from __future__ import annotations

from pathlib import Path

from scl_framework.cli.commands._common import announce, split_methods, split_names, write_json
from scl_framework.cli.options import add_compute_args, add_plugin_options, command_plugins
from scl_framework.experiments import BACKENDS


def register(subparsers) -> None:
    parser = subparsers.add_parser("reproduce", help="the paper's simulation table: every task order x method")
    add_reproduce_args(parser)
    parser.set_defaults(func=run)


def add_reproduce_args(parser, out: str = "reproduction", command: str = "reproduce") -> None:
    parser.add_argument("--quick", action="store_true", help="the quick profile: cells of budget reproduce-quick (100 steps per task on 60 s "
                        "of data; scl run's quick is 50 steps on 200 s)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per cell (default: 5, quick: 2)")
    parser.add_argument("--agents", type=int, help="pedestrians per environment (10/20: the dense rows)")
    parser.add_argument("--methods", help="comma-separated methods, each NAME or NAME[key=value,...], e.g. "
                                          "'vanilla,scl,lwf[lam=10]' (default: cv,vanilla,ewc,coreset,scl,si,"
                                          "si+coreset,offline)")
    parser.add_argument("--reference", default=None,
                        help="the method the paired tests compare every other with, as written in --methods "
                             "(default scl)")
    parser.add_argument("--orders", help="semicolon-separated task orders, e.g. 'square,obstacle,hall;"
                                         "hall,obstacle,square' (default: the paper's four)")
    parser.add_argument("--predictor", default="lstm_grid", help="the learned predictor (default lstm_grid)")
    parser.add_argument("--predictors", help="comma-separated learned predictors, e.g. lstm,lstm_grid: the "
                                             "predictor becomes an axis of the grid (overrides --predictor)")
    if command == "reproduce":
        parser.add_argument("--tasks-file", help="a study file (TOML): simulated and recorded environments by "
                                                 "name, and their orders (docs/reproduction.md)")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local process pool or Ray tasks")
    parser.add_argument("--address", help="Ray cluster address (ray backend; default: a local Ray instance)")
    parser.add_argument("--workers", type=int, help="cells at once (default: one per CPU core)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per cell (default 1)")
    add_compute_args(parser)
    parser.add_argument("--out", default=out, help=f"output directory (default {out})")
    parser.add_argument("--fresh", action="store_true",
                        help="recompute every cell (default: resume from the finished cells in OUT/cells)")
    parser.add_argument("--report-only", action="store_true",
                        help="write the outputs from the cells finished so far in OUT/cells and run nothing")
    parser.add_argument("--json", dest="json_out", help="also write the reproduction JSON here")
    add_plugin_options(parser, command)


def job_from_args(args):
    from scl_framework.experiments.grid import METHODS, ORDERS, REFERENCE_METHOD
    from scl_framework.experiments.reproduce import Reproduction

    study = None
    if getattr(args, "tasks_file", None):
        from scl_framework.experiments.study import default_orders, load_study

        study = load_study(args.tasks_file)
    orders = [tuple(split_names(o)) for o in args.orders.split(";") if o.strip()] if args.orders else \
        (default_orders(study) if study else list(ORDERS))
    predictors = split_names(args.predictors)
    plugins = command_plugins(args, {"own_progress": True})  # the grid draws its own bars
    plugin_options = dict(plugins.options)
    return Reproduction(
        out=Path(args.out), profile="quick" if args.quick else "paper",
        seeds=args.seeds if args.seeds is not None else (2 if args.quick else 5), agents=args.agents,
        methods=split_methods(args.methods) or (study.methods if study and study.methods else list(METHODS)),
        reference=args.reference or REFERENCE_METHOD, orders=orders, predictor=args.predictor,
        predictors=predictors or None, study=study,
        backend=args.backend, address=args.address, workers=args.workers, threads=args.threads,
        device=args.device or "cpu", precision=args.precision or "fp32",
        plugin_options=plugin_options, plugins=plugins, fresh=args.fresh,
        report_only=args.report_only,
    )


def execute(args) -> dict:
    """Run (or with ``--report-only`` report on) the reproduction of ``args``, print its table and summary."""
    announce(args)
    from scl_framework.experiments.reproduce import reproduce

    data = reproduce(job_from_args(args))
    report = data.pop("report", [])
    write_json(args.json_out, data)
    print((Path(args.out) / "table.md").read_text())
    if data.get("report_only"):
        print(f"outputs in {args.out}/ from {data['cells_finished']} of {data['cells_total']} finished cells")
    else:
        print(f"outputs in {args.out}/; {data['wall_s']:.0f} s")
        for line in report:
            print(line)
    return data


def run(args) -> int:
    execute(args)
    return 0
