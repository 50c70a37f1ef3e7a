"""``error-drift`` settings replayed on a study's saved signals (open loop), for tuning.

    .venv/bin/python examples/replay_error_drift.py FALSE_ALARM_STUDY[,...] DETECTION_STUDY[,...]

FALSE_ALARM_STUDY: the ``--out`` of ``boundary_study --false-alarms`` (single-place streams: every
alarm is false); DETECTION_STUDY: the ``--out`` of a ``--modes detected`` study of 120 s streams
(true boundaries at 96 and 192 s); several of either, comma-separated. For each setting of a small grid, prints the alarms per hour on
the first and, on the second, how many true boundaries ``error-drift`` alone finds within 30 s and
its false alarms. Signals saved before commit 071d1e0 hold each window's mean error only, and
``median`` falls back to it there. Open loop: the signals stay the recorded ones, no cut forced by a maximum task
length (docs/boundaries.md, "How the defaults were chosen").
"""
import itertools
import json
import sys
from pathlib import Path

from scl_framework.experiments.boundary_study import replay

TRUE, TOLERANCE = (96.0, 192.0), 30.0


def alarms(signal: dict, options: dict) -> list[float]:
    return replay(signal, "error-drift", options, max_task_s=None)  # no forced cuts: every time is an alarm


def signals(studies: str) -> list[dict]:
    return [json.loads(p.read_text()) for study in studies.split(",") for p in sorted(Path(study).glob("signals/*.json"))]


single, multi = signals(sys.argv[1]), signals(sys.argv[2])
hours = sum(s["time"][-1] - s["time"][0] for s in single) / 3600
print(f"{len(single)} single-place streams ({hours:.1f} h), {len(multi)} multi-place runs")
print("location threshold delta cap | false alarms (per hour) | found of true (false alarms) | mean delay (s)")
grid = itertools.product(["median", "mean"], [2.0, 3.0, 4.0, 6.0, 8.0], [0.2, 0.3], [None, 0.5, 0.8])
for location, threshold, delta, cap in grid:
    options = {"error-drift": {"threshold": threshold, "delta": delta, "cap": cap, "location": location}}
    false = sum(len(alarms(s, options)) for s in single)
    delays, wrong = [], 0
    for s in multi:
        times = alarms(s, options)
        delays += [min(t - b for t in times if b <= t <= b + TOLERANCE) for b in TRUE
                   if any(b <= t <= b + TOLERANCE for t in times)]
        wrong += sum(not any(b <= t <= b + TOLERANCE for b in TRUE) for t in times)
    delay = f"{sum(delays) / len(delays):.1f}" if delays else "-"
    print(f"{location} {threshold} {delta} {cap} | {false} ({false / hours:.2f}) | {len(delays)} of {len(TRUE) * len(multi)} "
          f"({wrong}) | {delay}")
