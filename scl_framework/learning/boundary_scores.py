"""How well detected task boundaries match the true ones: delay, misses, false alarms.

Each true boundary is found by the first detected boundary at or after it, no
more than ``tolerance_s`` later and before the next true boundary; its delay is
the difference. A true boundary without one is missed; every detected boundary
that found none is a false alarm (an early one too: a detector cannot see an
environment before it begins). False alarms per hour are counted over the
stream's length.
"""
from __future__ import annotations

import math
from typing import Any, Sequence


def boundary_scores(detected: Sequence[float], true: Sequence[float], stream_s: float,
                    tolerance_s: float = 30.0) -> dict[str, Any]:
    """``{"delays_s": [...] (None: missed), "missed", "false_alarms", "false_alarms_per_hour", "tolerance_s"}``."""
    detected, true = sorted(detected), sorted(true)
    used: set[int] = set()
    delays: list[float | None] = []
    for i, boundary in enumerate(true):
        end = min(boundary + tolerance_s, true[i + 1] if i + 1 < len(true) else math.inf)
        match = next((j for j, d in enumerate(detected) if j not in used and boundary - 1e-9 <= d <= end + 1e-9
                      and (i + 1 >= len(true) or d < true[i + 1] - 1e-9)), None)
        if match is None:
            delays.append(None)
        else:
            used.add(match)
            delays.append(round(detected[match] - boundary, 6))
    false_alarms = len(detected) - len(used)
    return {"delays_s": delays, "missed": sum(d is None for d in delays), "false_alarms": false_alarms,
            "false_alarms_per_hour": false_alarms / (stream_s / 3600.0) if stream_s > 0 else 0.0,
            "tolerance_s": tolerance_s}
