"""Boundary detectors from a name: ``error-drift``, ``error-drift|map-change``, with task-length bounds.

``a|b`` is a boundary whenever either part says so (:class:`AnyOf`; its onset is the earliest
of the parts that said so); every
detector the drivers use is wrapped in :class:`Bounded`, which keeps tasks
between a minimum length (a detector cannot make a task too short to learn
from) and a maximum length (nor let one grow without bound). The detectors
are looked up in the ``scl_framework.detectors`` entry-point group, so a
third-party detector is used by name exactly like a built-in.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from scl_framework.core import registry
from scl_framework.core.errors import UnknownNameError, UserError
from scl_framework.learning.boundary import BoundaryDetector, Observation

FILES = "files"
"""``scl stream --boundaries files``: not a detector: each file is a task (the default there)."""
DEFAULT = "fixed"
"""The detector where none is named (the live learner, ``scl stream --boundaries fixed``)."""
DEFAULT_MIN_TASK_S = 20.0
"""Default minimum task length (s): about three example windows (6 s each) per pedestrian and some
hundreds of examples; shorter tasks are too small to learn from (docs/boundaries.md)."""
DEFAULT_MAX_TASK_S = 600.0
"""Default maximum task length (s): three paper tasks; past it a task ends whatever the detector says."""


class AnyOf:
    """``a|b``: a boundary when any part says so; every part sees every window."""

    def __init__(self, parts: Sequence[BoundaryDetector]) -> None:
        self.parts = list(parts)
        self._said = [False] * len(self.parts)

    def observe(self, observation: Observation) -> bool:
        self._said = [bool(part.observe(observation)) for part in self.parts]  # every part, no short circuit
        return any(self._said)

    def onset(self) -> float | None:
        """The earliest :func:`onset` of the parts that just said boundary."""
        found = [t for part, said in zip(self.parts, self._said) if said and (t := onset(part)) is not None]
        return min(found) if found else None

    def statistics(self) -> dict[str, float]:
        """Every part's ``statistics()`` (a detector may expose named numbers for the run's signal)."""
        return {k: v for part in self.parts if hasattr(part, "statistics") for k, v in part.statistics().items()}

    def reset(self) -> None:
        for part in self.parts:
            part.reset()

    def state_dict(self) -> dict[str, Any]:
        return {"parts": [part.state_dict() for part in self.parts]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for part, saved in zip(self.parts, state["parts"]):
            part.load_state_dict(saved)


class Bounded:
    """Keeps a detector's tasks within ``[min_task_s, max_task_s]`` seconds of stream time.

    The inner detector sees every window (also those inside the minimum length, so that its
    statistics stay current); its boundaries are ignored before ``min_task_s`` and one is forced
    at ``max_task_s``. ``forced`` counts the forced ones.
    """

    def __init__(self, detector: BoundaryDetector, min_task_s: float = DEFAULT_MIN_TASK_S,
                 max_task_s: float | None = DEFAULT_MAX_TASK_S) -> None:
        if min_task_s < 0 or (max_task_s is not None and max_task_s < min_task_s):
            raise UserError(f"task length bounds must satisfy 0 <= min <= max, got min {min_task_s} s, "
                            f"max {max_task_s} s")
        self.detector, self.min_task_s, self.max_task_s = detector, float(min_task_s), max_task_s
        self.forced = 0
        self._last: tuple[Observation, bool] | None = None
        """The last observation and whether the inner detector said boundary there (for :meth:`onset`)."""

    def observe(self, observation: Observation) -> bool:
        said = bool(self.detector.observe(observation))
        self._last = (observation, said)
        if self.max_task_s is not None and observation.task_time >= self.max_task_s - 1e-9:
            self.forced += not said
            return True
        return said and observation.task_time >= self.min_task_s - 1e-9

    def onset(self) -> float | None:
        """The inner detector's :func:`onset` of the boundary just said, kept inside the task and at least
        ``min_task_s`` after its start; None for a forced boundary or an inner detector without onsets."""
        if self._last is None or not self._last[1]:
            return None
        observation = self._last[0]
        found = onset(self.detector)
        if found is None:
            return None
        return min(observation.time, max(found, observation.time - observation.task_time + self.min_task_s))

    def statistics(self) -> dict[str, float]:
        """The inner detector's ``statistics()``, if it has any."""
        return self.detector.statistics() if hasattr(self.detector, "statistics") else {}

    def reset(self) -> None:
        self.detector.reset()

    def state_dict(self) -> dict[str, Any]:
        return {"detector": self.detector.state_dict(), "forced": self.forced}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.detector.load_state_dict(state["detector"])
        self.forced = state["forced"]


def onset(detector: BoundaryDetector) -> float | None:
    """Where the change that ``detector`` just reported began (stream seconds), if it can tell
    (:meth:`~scl_framework.learning.boundary.BoundaryDetector.onset` is optional); else None."""
    found = getattr(detector, "onset", None)
    return found() if callable(found) else None


def detector_names(spec: str) -> list[str]:
    """``"error-drift|map-change"`` -> its parts; a one-line error for an empty part."""
    parts = [part.strip() for part in spec.split("|")]
    if not spec.strip() or any(not part for part in parts):
        raise UserError(f"--boundaries: bad value '{spec}' (expected NAME or NAME|NAME)")
    return parts


def build_detector(spec: str, context: Mapping[str, Any] | None = None,
                   options: Mapping[str, Mapping[str, Any]] | None = None,
                   min_task_s: float = DEFAULT_MIN_TASK_S,
                   max_task_s: float | None = DEFAULT_MAX_TASK_S) -> Bounded:
    """The detector named by ``spec`` (``a`` or ``a|b``), bounded in task length.

    ``context`` holds what the driver knows that a detector may ask for by naming it as a
    constructor argument (``task_length``: the configured task length in seconds); ``options``
    gives each named detector its own keyword arguments (``{"error-drift": {"delta": 0.01}}``).
    """
    context, options = dict(context or {}), dict(options or {})
    parts = []
    for name in detector_names(spec):
        if name == FILES:
            raise UserError(f"--boundaries: '{FILES}' cannot be combined with a detector (in '{spec}')")
        try:
            factory = registry.get("detectors", name)
        except UnknownNameError:
            known = ", ".join([FILES, *registry.names("detectors")])
            raise UnknownNameError(f"--boundaries: unknown boundary detector '{name}' in '{spec}'; known: {known}, "
                                   "or any NAME|NAME") from None
        accepted = registry.parameters(factory)
        wanted = {k: v for k, v in context.items() if k in accepted}
        parts.append(registry.construct("boundary detector", name, factory, {**wanted, **options.get(name, {})}))
    return Bounded(parts[0] if len(parts) == 1 else AnyOf(parts), min_task_s, max_task_s)
