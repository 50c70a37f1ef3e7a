"""``scl new strategy NAME [--out DIR]``: a package skeleton for a new strategy, with its entry point and a test.

The skeleton is an installable package (``pip install -e DIR``) whose one
module holds a strategy class with the hooks most strategies start from, an
option with a default, and its state; its test runs
:func:`scl_framework.testing.check_strategy` on the installed name.
"""
from __future__ import annotations

import re
from pathlib import Path

from scl_framework.core.atomic import write_atomic
from scl_framework.core.errors import UserError

MODULE = '''"""{title}: a strategy for scl-framework (describe the method here: what it keeps, what it adds to the loss)."""
from __future__ import annotations

from typing import Any

from scl_framework.learning.hookspecs import hookimpl
from scl_framework.learning.model_tools import RecordedPredictions, frozen_copy, velocity_mse


class {cls}:
    """One line that says what the strategy does (shown by `scl list --strategies`)."""

    def __init__(self, lam: float = 1.0) -> None:
        self.lam = float(lam)
        self.teacher = None
        self.saved = None
        self.examples = self.targets = None

    @hookimpl
    def scl_before_task(self, task_data):
        """A task begins: its examples (here: for the teacher to predict once, at the first step)."""
        self.examples, self.targets = task_data, None

    @hookimpl
    def scl_after_task(self, model):
        """The task boundary: consolidate (here: keep a frozen copy of the model)."""
        self.teacher, self.saved, self.examples, self.targets = frozen_copy(model), None, None, None

    @hookimpl
    def scl_batch_loss(self, task, model, batch, predictions):
        """A term of every step's loss, with the batch and its predictions [B, T, H, 2]."""
        if self.teacher is None and self.saved:
            self.teacher, self.saved = frozen_copy(model, self.saved), None
        if self.teacher is None:
            return None
        if self.targets is None:  # the teacher's predictions on the task's examples, recorded once
            self.targets = RecordedPredictions(self.teacher, self.examples, visits=task.steps * len(batch))
        return self.lam * velocity_mse(predictions, self.targets(batch)).mean()

    def state_dict(self) -> dict[str, Any]:
        weights = self.teacher.state_dict() if self.teacher is not None else self.saved
        return {{"teacher": dict(weights or {{}})}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.teacher, self.saved, self.targets = None, dict(state["teacher"]) or None, None
'''

PYPROJECT = '''[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "scl-{name}"
version = "0.1.0"
description = "{title}, an scl-framework strategy"
requires-python = ">=3.10"
dependencies = ["scl-framework"]

[project.entry-points."scl_framework.strategies"]
{name} = "{module}:{cls}"

[tool.setuptools]
py-modules = ["{module}"]
'''

TEST = '''"""The framework's checks on the installed strategy: pip install -e . && pytest"""
from scl_framework.testing import check_strategy


def test_{module}_passes_the_framework_checks():
    check_strategy("{name}")


def test_{module}_combines_with_a_built_in():
    check_strategy("{name}+coreset")
'''


def register(subparsers) -> None:
    parser = subparsers.add_parser("new", help="a package skeleton for a new strategy (entry point and test)")
    parser.add_argument("kind", choices=["strategy"], help="what to create")
    parser.add_argument("name", help="the strategy's name, e.g. my-lwf (lower case, digits, - or _)")
    parser.add_argument("--out", help="the package folder to create (default: ./scl-NAME)")
    parser.set_defaults(func=run)


def skeleton(name: str, out: Path) -> list[Path]:
    """Write the package of strategy ``name`` into ``out`` (which must not exist or be empty)."""
    if not re.fullmatch(r"[a-z][a-z0-9_-]*", name):
        raise UserError(f"bad strategy name '{name}': lower-case letters, digits, - and _, starting with a letter "
                        "(no +, which joins strategies)")
    if out.exists() and any(out.iterdir()):
        raise UserError(f"{out}: exists and is not empty")
    module = name.replace("-", "_")
    cls = "".join(part.capitalize() for part in re.split(r"[-_]", name))
    values = {"name": name, "module": module, "cls": cls, "title": cls}
    files = {out / f"{module}.py": MODULE, out / "pyproject.toml": PYPROJECT,
             out / "tests" / f"test_{module}.py": TEST}
    for path, text in files.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, text.format(**values))
    return list(files)


def run(args) -> int:
    out = Path(args.out or f"scl-{args.name}")
    for path in skeleton(args.name, out):
        print(path)
    print(f"next: pip install -e {out} && pytest {out}/tests && scl run --strategy {args.name}")
    return 0
