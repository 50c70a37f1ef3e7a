"""Task boundaries decided by the learner: the protocol of a boundary detector.

A robot does not know when it has entered a new environment. A *boundary
detector* watches one signal per window of the stream (0.2 s: one frame) and
says whether the current task ends there. The driver that plays the stream
(``scl stream --boundaries ...``, :class:`~scl_framework.drivers.online_learner.OnlineLearner`)
builds the signal, asks the detector, consolidates at a boundary and calls
:meth:`BoundaryDetector.reset` when the next task starts.

Detectors are plugins in their own entry-point group, ``scl_framework.detectors``
(the built-ins ``fixed``, ``error-drift`` and ``map-change`` register there
exactly as a third-party package would); :mod:`scl_framework.learning.boundary_factory`
builds them from a name such as ``error-drift|map-change``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable


@dataclass(frozen=True)
class Observation:
    """What a detector sees of one window of the stream.

    ``error`` is the live prediction error known at ``time``: the mean ADE (metres) of the
    predictions whose 3 s horizon ended at this window, made by the model that was serving,
    scored in hindsight against what the pedestrians then did (NaN: no prediction completed
    here). ``map_change`` is the fraction of occupancy cells that differ from the map at the
    current task's start (1.0 for a map of another size or place; 0.0 without maps).
    ``inputs`` summarise what the predictor sees (``input-shift``), known ``t_pred`` before the error.
    """

    time: float
    """Stream seconds of this window."""
    task_time: float
    """Seconds since the current task started."""
    error: float = math.nan
    map_change: float = 0.0
    n_errors: int = 0
    """How many predictions ``error`` averages."""
    inputs: Any = None
    """[n, d] float array: one row per example whose input window ended in this window
    (:func:`scl_framework.features.input_summary.input_summary`), None where the driver gives none."""
    errors: Any = None
    """[n_errors] float array: the errors ``error`` averages, one per prediction (``error-drift``
    takes their median), None where the driver gives only the mean."""
    baseline_errors: Any = None
    """[n_errors] float array: the constant-velocity prediction's error on each of the same examples
    (:func:`scl_framework.learning.metrics.constant_velocity_errors`; ``error-drift``'s ``baseline="cv"``),
    None where the driver gives none."""


@runtime_checkable
class BoundaryDetector(Protocol):
    """Observe one window's signal, say whether the current task ends here; resettable, savable.

    Optional: ``onset() -> float | None``, asked right after :meth:`observe` said boundary: the
    stream time where the change began (a detector sees a change seconds after it). The driver then
    ends the old task with the examples whose labels were known before it, and the next task starts
    there (:func:`~scl_framework.learning.boundary_factory.onset`; None or no such method: at the detection).
    """

    def observe(self, observation: Observation) -> bool:
        """True: the current task ends at this window (the next one starts with the next window)."""
        ...

    def reset(self) -> None:
        """A new task starts: forget what was learned about the previous one's signal."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue detecting after a restart, as plain data (numbers, strings,
        lists, dicts, tensors): checkpoints hold it and load with ``weights_only``, no pickled object."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`."""
        ...
