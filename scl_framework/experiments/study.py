"""Study files: ``scl reproduce --tasks-file study.toml`` on simulated and recorded environments.

A study names each environment of the grid (docs/cli-contract.md, "Study
file"): ``[environments.NAME]`` with ``env = "square"`` (and any option of that
environment, ``agents`` included) is simulated exactly as ``scl reproduce``
simulates it (each seed its own streams); one with ``tracks`` is recorded data,
the same for every seed: its files (played back to back), an optional ``map``,
the ``columns`` mapping, the ``time_unit``, and ``validation`` files (default:
the last ``val_fraction`` = 20 % of each file), whose windows start every
``val_stride`` seconds of each track (default 1); one with ``bag`` is recorded
in a ROS bag (optional ``tracks_topic``, ``map_topic``, ``val_fraction``,
``val_stride``), its map taken from the bag. ``[study] orders`` gives the
task orders (default: every environment, in the file's order), ``[study] methods``
the methods, with options as ``--methods`` takes them (``"lwf[lam=10]"``; default:
``--methods``'s). Paths are
relative to the file. A bad file is a one-line error naming the file and key.
"""
from __future__ import annotations

import dataclasses
import hashlib
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from scl_framework.core import registry
from scl_framework.core.config import RunConfig
from scl_framework.core.errors import UserError
from scl_framework.core.frame import DT
from scl_framework.sources.environment import build_environment
from scl_framework.sources.recorded import (TIME_UNITS, RecordedPlace, parse_columns, read_tracks, recording_task,
                                            val_stride_steps)
from scl_framework.sources.tasks import TaskSpec, simulated_tasks

RECORDED_KEYS = ("tracks", "map", "columns", "time_unit", "validation", "val_fraction", "val_stride")
BAG_KEYS = ("bag", "tracks_topic", "map_topic", "val_fraction", "val_stride")


@dataclass(frozen=True)
class StudyEnvironment:
    """One ``[environments.NAME]`` of a study, paths resolved."""

    name: str
    env: str | None = None
    """Simulated: the registered environment; None: recorded."""
    options: dict[str, Any] = field(default_factory=dict)
    """Simulated: the environment's options (``agents`` included)."""
    tracks: tuple[str, ...] = ()
    map: str | None = None
    columns: dict[str, str] | None = None
    time_unit: str = "s"
    validation: tuple[str, ...] = ()
    val_fraction: float = 0.2
    val_stride: float = 1.0
    bag: str | None = None
    """Recorded in a ROS bag (``bag = "run.mcap"``, docs/recorded-streams.md): its path."""
    tracks_topic: str | None = None
    map_topic: str | None = None
    digest: str = ""
    """Recorded: sha256 of the entry and its files' bytes (the example cache's key, the resume check)."""

    @property
    def recorded(self) -> bool:
        return self.env is None


@dataclass(frozen=True)
class Study:
    """A parsed study file."""

    path: str
    environments: dict[str, StudyEnvironment]
    orders: list[tuple[str, ...]] | None = None
    methods: list[str] | None = None
    """``[study] methods`` (None: the command line's ``--methods``, or the default methods)."""

    def fingerprint(self) -> dict[str, Any]:
        """What the study's cells depend on (the resume check): every entry, files by content."""
        return {name: ({"env": e.env, "options": e.options} if not e.recorded else {"recorded": e.digest})
                for name, e in self.environments.items()}


def _fail(path: Path, key: str, message: str) -> UserError:
    return UserError(f"{path}: {key}: {message}")


def _paths(path: Path, key: str, value: Any) -> tuple[str, ...]:
    values = [value] if isinstance(value, str) else value
    if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
        raise _fail(path, key, f"expected a file name or a list of them, got {value!r}")
    resolved = []
    for item in values:
        file = (path.parent / item).resolve()
        if not file.is_file():
            raise _fail(path, key, f"file not found: {file}")
        resolved.append(str(file))
    return tuple(resolved)


def _number(path: Path, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(path, key, f"expected a number, got {value!r}")
    return float(value)


def _recorded(path: Path, name: str, table: dict[str, Any]) -> StudyEnvironment:
    where = f"environments.{name}"
    unknown = sorted(set(table) - set(RECORDED_KEYS))
    if unknown:
        raise _fail(path, f"{where}.{unknown[0]}", f"unknown key; a recorded environment has {', '.join(RECORDED_KEYS)}")
    tracks = _paths(path, f"{where}.tracks", table["tracks"])
    validation = _paths(path, f"{where}.validation", table["validation"]) if "validation" in table else ()
    map_path = _paths(path, f"{where}.map", table["map"])[0] if "map" in table else None
    columns = None
    if "columns" in table:
        given = table["columns"]
        if not isinstance(given, dict) or not all(isinstance(v, str) for v in given.values()):
            raise _fail(path, f"{where}.columns", f"expected a table of FIELD = \"COLUMN\", got {given!r}")
        try:
            columns = parse_columns(",".join(f"{k}={v}" for k, v in given.items()))
        except UserError as exc:
            raise _fail(path, f"{where}.columns", str(exc).removeprefix("--columns: ")) from None
    time_unit = table.get("time_unit", "s")
    if time_unit not in TIME_UNITS:
        raise _fail(path, f"{where}.time_unit", f"unknown unit {time_unit!r}; known: {', '.join(TIME_UNITS)}")
    fraction, stride = _validation_split(path, where, table)
    try:
        val_stride_steps(stride)
        occupancy = None
        if map_path:
            from scl_framework.core.maps import load_ros_map
            occupancy = load_ros_map(map_path)
        window = (RunConfig.t_tbptt + RunConfig.t_pred) * DT
        for file in (*tracks, *validation):
            recording = read_tracks(file, columns, time_unit, occupancy)
            if not recording.frames:
                raise UserError(f"{file}: no usable rows")
            held_out = (recording.end + DT - recording.start) * (1 if validation else fraction)
            if (file in validation or not validation) and held_out < window:
                raise UserError(f"{file}: its validation part is {held_out:.1f} s, shorter than one {window:.0f} s "
                                "example; give a longer recording, a larger val_fraction or validation files")
    except UserError as exc:
        raise _fail(path, where, str(exc)) from None
    except (OSError, ValueError) as exc:
        raise _fail(path, where, str(exc)) from None
    entry = StudyEnvironment(name=name, tracks=tracks, map=map_path, columns=columns, time_unit=time_unit,
                             validation=validation, val_fraction=fraction, val_stride=stride)
    digest = hashlib.sha256(repr(dataclasses.astuple(entry)).encode())
    for file in (*tracks, *validation, *([map_path] if map_path else [])):
        digest.update(Path(file).read_bytes())
    return dataclasses.replace(entry, digest=digest.hexdigest())


def _validation_split(path: Path, where: str, table: dict[str, Any]) -> tuple[float, float]:
    """A recorded environment's ``val_fraction`` (default 0.2, in (0, 1)) and ``val_stride`` (default 1 s)."""
    fraction = _number(path, f"{where}.val_fraction", table.get("val_fraction", 0.2))
    if not 0 < fraction < 1:
        raise _fail(path, f"{where}.val_fraction", f"must be in (0, 1), got {fraction}")
    return fraction, _number(path, f"{where}.val_stride", table.get("val_stride", 1.0))


def _bagged(path: Path, name: str, table: dict[str, Any]) -> StudyEnvironment:
    """A recorded environment in one ROS bag (a file, or a ROS 2 bag folder)."""
    from scl_framework.sources.bag import read_bag

    where = f"environments.{name}"
    unknown = sorted(set(table) - set(BAG_KEYS))
    if unknown:
        raise _fail(path, f"{where}.{unknown[0]}", f"unknown key; an environment from a bag has {', '.join(BAG_KEYS)}")
    if not isinstance(table["bag"], str):
        raise _fail(path, f"{where}.bag", f"expected a bag path, got {table['bag']!r}")
    bag = (path.parent / table["bag"]).resolve()
    if not bag.exists():
        raise _fail(path, f"{where}.bag", f"bag not found: {bag}")
    topics = {}
    for key in ("tracks_topic", "map_topic"):
        if key in table and not isinstance(table[key], str):
            raise _fail(path, f"{where}.{key}", f"expected a topic name, got {table[key]!r}")
        topics[key] = table.get(key)
    fraction, stride = _validation_split(path, where, table)
    try:
        val_stride_steps(stride)
        recording, _ = read_bag(bag, topics["tracks_topic"], topics["map_topic"])
        held_out = (recording.end + DT - recording.start) * fraction
        window = (RunConfig.t_tbptt + RunConfig.t_pred) * DT
        if held_out < window:
            raise UserError(f"{bag}: its validation part is {held_out:.1f} s, shorter than one {window:.0f} s "
                            "example; give a longer recording or a larger val_fraction")
    except (UserError, OSError, ValueError) as exc:
        raise _fail(path, where, str(exc)) from None
    entry = StudyEnvironment(name=name, bag=str(bag), val_fraction=fraction, val_stride=stride, **topics)
    digest = hashlib.sha256(repr(dataclasses.astuple(entry)).encode())
    for file in sorted(bag.rglob("*")) if bag.is_dir() else [bag]:
        if file.is_file():
            digest.update(file.read_bytes())
    return dataclasses.replace(entry, digest=digest.hexdigest())


def _simulated(path: Path, name: str, table: dict[str, Any]) -> StudyEnvironment:
    where = f"environments.{name}"
    env = table["env"]
    if not isinstance(env, str):
        raise _fail(path, f"{where}.env", f"expected an environment name, got {env!r}")
    options = {k: v for k, v in table.items() if k != "env"}
    try:
        registry.get("environments", env)
    except UserError as exc:
        raise _fail(path, f"{where}.env", str(exc)) from None
    try:
        build_environment(env, seed=0, **options)
    except (UserError, TypeError, ValueError) as exc:
        keys = ", ".join(sorted(options)) or "(none)"
        raise _fail(path, where, f"environment '{env}' refuses its options {keys}: {exc}") from None
    return StudyEnvironment(name=name, env=env, options=options)


def load_study(file: str | Path) -> Study:
    """Parse and check a study file (module docstring); every error names the file and the key."""
    path = Path(file)
    if not path.is_file():
        raise UserError(f"{path}: study file not found")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - {"environments", "study"})
    if unknown:
        raise _fail(path, unknown[0], "unknown table; a study file has [environments.NAME] and [study]")
    tables = data.get("environments")
    if not isinstance(tables, dict) or not tables:
        raise _fail(path, "environments", "no [environments.NAME] table; a study needs at least one")
    environments = {}
    for name, table in tables.items():
        where = f"environments.{name}"
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
            raise _fail(path, where, "a name may hold only letters, digits, '_', '.' and '-'")
        if not isinstance(table, dict):
            raise _fail(path, where, "expected a table")
        if sum(key in table for key in ("env", "tracks", "bag")) != 1:
            raise _fail(path, where, "give either env (simulated), tracks (recorded) or bag (a ROS bag)")
        environments[name] = (_simulated(path, name, table) if "env" in table else
                              _bagged(path, name, table) if "bag" in table else _recorded(path, name, table))
    study = data.get("study", {})
    if not isinstance(study, dict) or set(study) - {"orders", "methods"}:
        bad = sorted(set(study) - {"orders", "methods"}) if isinstance(study, dict) else ["study"]
        raise _fail(path, f"study.{bad[0]}" if isinstance(study, dict) else "study",
                    "unknown key; [study] has orders and methods")
    methods = None
    if "methods" in study:
        given = study["methods"]
        if not isinstance(given, list) or not all(isinstance(m, str) and m.strip() for m in given):
            raise _fail(path, "study.methods", f"expected a list of methods like \"lwf[lam=10]\", got {given!r}")
        from scl_framework.core.method_spec import parse_method

        for method in given:
            try:
                parse_method(method)
            except UserError as exc:
                raise _fail(path, "study.methods", str(exc)) from None
        methods = [m.strip() for m in given]
    orders = None
    if "orders" in study:
        given = study["orders"]
        if not isinstance(given, list) or not given or not all(isinstance(o, str) for o in given):
            raise _fail(path, "study.orders", f"expected a list of orders like \"a,b\", got {given!r}")
        orders = [tuple(n.strip() for n in order.split(",") if n.strip()) for order in given]
    result = Study(str(path), environments, orders, methods)
    if orders:
        check_orders(result, orders, "study.orders")
    return result


def check_orders(study: Study, orders: Sequence[Sequence[str]], key: str = "--orders") -> None:
    """Every name of ``orders`` is an environment of ``study`` (else one line naming file, key and name)."""
    for order in orders:
        if not order:
            raise _fail(Path(study.path), key, "an empty order")
        for name in order:
            if name not in study.environments:
                raise _fail(Path(study.path), key, f"'{name}' (in '{','.join(order)}') is no environment of the "
                                                   f"file; known: {', '.join(study.environments)}")


def default_orders(study: Study) -> list[tuple[str, ...]]:
    """``[study] orders``, else one order of every environment in the file's order."""
    return list(study.orders) if study.orders else [tuple(study.environments)]


def study_tasks(environments: dict[str, StudyEnvironment], order: Sequence[str], config: RunConfig
                ) -> list[TaskSpec]:
    """The tasks of one cell: ``order``'s environments, simulated ones as ``scl reproduce`` simulates
    them for ``config`` (seed, task length, agents, options), recorded ones from their files."""
    tasks = []
    options = dict(config.environment_options)
    val_duration = options.pop("val_duration", None)
    for index, name in enumerate(order):
        entry = environments[name]
        if entry.bag is not None:
            from scl_framework.sources.bag import bag_task

            tasks.append(bag_task(name, entry.bag, entry.tracks_topic, entry.map_topic, entry.val_fraction,
                                  entry.val_stride, key=f"recorded|{entry.digest}"))
            continue
        if entry.recorded:
            place = RecordedPlace(entry.tracks, entry.map, entry.columns, entry.time_unit, entry.validation,
                                  entry.val_fraction, entry.val_stride)
            tasks.append(recording_task(name, place, key=f"recorded|{entry.digest}"))
            continue
        occurrence = list(order[:index]).count(name)
        own = dict(entry.options)
        agents = own.pop("agents", config.agents)
        task = simulated_tasks([entry.env] * (occurrence + 1), config.seed, config.task_length, agents,
                               val_duration, **{**options, **own})[occurrence]
        tasks.append(dataclasses.replace(task, name=name))
    return tasks
