"""A run's and a study's record in the plugins: start, then end or failed, whatever happens between.

:class:`TrackedRun` wraps one run in ``scl_run_start`` / ``scl_run_end`` /
``scl_run_failed``; :class:`TrackedStudy` a group of runs (a reproduction) in
``scl_study_start`` / ``scl_study_end`` / ``scl_study_failed``. Used as a
context manager, either reports any exception of its body to the plugins
before the exception propagates, so that no tracker record stays RUNNING.
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence


def _lines(hooks, result: Mapping[str, Any]) -> list[str]:
    return [line for lines in hooks.scl_report_lines(result=dict(result)) if lines for line in lines]


class TrackedRun:
    """A run's record in the plugins: ``scl_run_start``, then ``scl_run_end`` or ``scl_run_failed``."""

    def __init__(self, hooks) -> None:
        self.hooks = hooks
        self.info: dict[str, Any] = {}
        """What the plugins returned at the start (e.g. ``{"mlflow_run_id": ...}``)."""
        self.active = False

    def start(self, config: Mapping[str, Any], run_name: str, tags: Mapping[str, str] | None = None,
              parent: Mapping[str, Any] | None = None, resumed: Mapping[str, Any] | None = None,
              plays_frames: bool = False) -> dict[str, Any]:
        self.active = True  # a plugin that refuses the run: those that started it close their record
        with self.failing():
            for part in self.hooks.scl_run_start(config=dict(config), run_name=run_name, tags=dict(tags or {}),
                                                 parent=dict(parent or {}), resumed=dict(resumed or {}),
                                                 plays_frames=plays_frames):
                self.info.update(part or {})
        return self.info

    def end(self, result: Mapping[str, Any]) -> dict[str, Any]:
        """The run result with what the plugins add to it (e.g. the final ``mlflow_run_id``)."""
        final = {**result, **self.info}
        for extra in self.hooks.scl_run_end(result=final):
            final.update(extra or {})
        self.active = False
        return final

    def fail(self, error: BaseException) -> None:
        if self.active:
            self.active = False
            self.hooks.scl_run_failed(error=error)

    @contextmanager
    def failing(self) -> Iterator["TrackedRun"]:
        """Reports an exception of the body to the plugins (``scl_run_failed``) before it propagates."""
        try:
            yield self
        except BaseException as error:
            self.fail(error)
            raise

    def report_lines(self, result: Mapping[str, Any]) -> list[str]:
        return _lines(self.hooks, result)


class TrackedStudy:
    """A study's record in the plugins: ``scl_study_start`` (-> the info every run of it gets as
    ``parent``), then ``scl_study_end`` or, on any exception in the ``with`` block, ``scl_study_failed``."""

    def __init__(self, hooks) -> None:
        self.hooks = hooks
        self.info: dict[str, Any] = {}
        self.active = False

    def start(self, name: str, params: Mapping[str, Any], tags: Mapping[str, str] | None = None,
              resumed: Mapping[str, Any] | None = None) -> dict[str, Any]:
        self.active = True
        for part in self.hooks.scl_study_start(name=name, params=dict(params), tags=dict(tags or {}),
                                               resumed=dict(resumed or {})):
            self.info.update(part or {})
        return self.info

    def end(self, summary: Mapping[str, float], artifacts: Sequence[Path], data: Mapping[str, Any]
            ) -> dict[str, Any]:
        """``data`` (the study's result) with what the plugins add to it, and their report lines."""
        final = dict(data)
        for extra in self.hooks.scl_study_end(summary=dict(summary), artifacts=list(artifacts)):
            final.update(extra or {})
        self.active = False
        final["report"] = _lines(self.hooks, final)
        return final

    def __enter__(self) -> "TrackedStudy":
        return self

    def __exit__(self, kind: Any, error: BaseException | None, traceback: Any) -> None:
        if error is not None and self.active:
            self.active = False
            self.hooks.scl_study_failed(error=error)
