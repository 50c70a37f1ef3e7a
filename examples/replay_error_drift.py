"""``error-drift`` settings replayed on a study's saved signals (open loop), for tuning.

    .venv/bin/python examples/replay_error_drift.py FALSE_ALARM_STUDY DETECTION_STUDY

FALSE_ALARM_STUDY: the ``--out`` of ``boundary_study --false-alarms`` (single-place streams: every
alarm is false); DETECTION_STUDY: the ``--out`` of a ``--modes detected`` study of 120 s streams
(true boundaries at 96 and 192 s). For each setting of a small grid, prints the alarms per hour on
the first and, on the second, how many true boundaries ``error-drift`` alone finds within 30 s and
its false alarms. Open loop: the signals stay the recorded ones, no cut forced by a maximum task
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


single = [json.loads(p.read_text()) for p in sorted(Path(sys.argv[1]).glob("signals/*.json"))]
multi = [json.loads(p.read_text()) for p in sorted(Path(sys.argv[2]).glob("signals/*.json"))]
hours = sum(s["time"][-1] - s["time"][0] for s in single) / 3600
print(f"{len(single)} single-place streams ({hours:.1f} h), {len(multi)} multi-place runs")
print("threshold delta grace_blocks | false alarms (per hour) | found of true (false alarms)")
for threshold, delta, grace in itertools.product([2.0, 3.0, 4.0, 5.0], [0.1, 0.15, 0.2], [5, 15, 30]):
    options = {"error-drift": {"threshold": threshold, "delta": delta, "grace_blocks": grace}}
    false = sum(len(alarms(s, options)) for s in single)
    found = wrong = 0
    for s in multi:
        times = alarms(s, options)
        found += sum(any(b <= t <= b + TOLERANCE for t in times) for b in TRUE)
        wrong += sum(not any(b <= t <= b + TOLERANCE for b in TRUE) for t in times)
    print(f"{threshold} {delta} {grace} | {false} ({false / hours:.2f}) | {found} of {len(TRUE) * len(multi)} ({wrong})")
