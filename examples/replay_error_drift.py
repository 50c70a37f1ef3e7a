"""``error-drift`` settings replayed on a study's saved signals (open loop), for tuning.

    .venv/bin/python examples/replay_error_drift.py FALSE_ALARM_STUDY[,...] DETECTION_STUDY[,...] [CV_STUDY[,...]]

FALSE_ALARM_STUDY: the ``--out`` of ``boundary_study --false-alarms`` (single-place streams: every
alarm is false); DETECTION_STUDY: the ``--out`` of a ``--modes detected`` study of 120 s streams
(true boundaries at 96 and 192 s); several of either, comma-separated. For each setting of a small grid, prints the alarms per hour on
the first and, on the second, how many true boundaries ``error-drift`` alone finds within 30 s and
its false alarms. Signals saved before commit 071d1e0 hold each window's mean error only, and
``median`` falls back to it there. Open loop: the signals stay the recorded ones, no cut forced by a maximum task
length (docs/boundaries.md, "How the defaults were chosen").

CV_STUDY: studies of ``--predictor cv --strategies vanilla`` over the same streams (``--modes true``
for the detection streams), for signals saved before the constant-velocity baseline was kept
(2026-12-21): each model signal gets the constant-velocity signal of its stream as its
``baseline_errors``; a signal holding window means only gets, for ``baseline="cv"``, the difference
of the two means as its error.
"""
import itertools
import json
import sys
from pathlib import Path

from scl_framework.experiments.boundary_study import replay

TRUE, TOLERANCE = (96.0, 192.0), 30.0


def stream_key(path: Path) -> str:
    """The stream a signal file plays: its name without the strategy (and mode) at its end."""
    parts = path.stem.split("-")
    return "-".join(parts[:-2] if parts[-1] in ("detected", "true", "fixed") else parts[:-1])


def with_baseline(signal: dict, cv: dict | None) -> dict:
    """``signal`` with the constant-velocity errors of ``cv`` (the same stream) as its baseline."""
    if cv is None or signal.get("baseline_errors") or len(cv["time"]) != len(signal["time"]):
        return signal
    if signal.get("errors"):
        return {**signal, "baseline_errors": cv["errors"]}
    return {**signal, "error_over_cv": [e - c for e, c in zip(signal["error"], cv["error"])]}


def alarms(signal: dict, options: dict) -> list[float]:
    if options["error-drift"].get("baseline") and "error_over_cv" in signal:  # window means only
        signal = {**signal, "error": signal["error_over_cv"]}
    return replay(signal, "error-drift", options, max_task_s=None)  # no forced cuts: every time is an alarm


def signals(studies: str, cv: dict[str, dict]) -> list[dict]:
    paths = [p for study in studies.split(",") for p in sorted(Path(study).glob("signals/*.json"))]
    return [with_baseline(json.loads(p.read_text()), cv.get(stream_key(p))) for p in paths]


cv_signals = {stream_key(p): json.loads(p.read_text()) for study in (sys.argv[3].split(",") if len(sys.argv) > 3 else [])
              for p in Path(study).glob("signals/*.json")}
single, multi = signals(sys.argv[1], cv_signals), signals(sys.argv[2], cv_signals)
hours = sum(s["time"][-1] - s["time"][0] for s in single) / 3600
print(f"{len(single)} single-place streams ({hours:.1f} h), {len(multi)} multi-place runs")
print("baseline location threshold delta cap | false alarms (per hour) | found of true (false alarms) | mean delay (s)")
grid = itertools.product([None, "cv"], ["median", "mean"], [1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0], [0.1, 0.2, 0.3],
                         [None, 0.5, 0.8])
for baseline, location, threshold, delta, cap in grid:
    options = {"error-drift": {"threshold": threshold, "delta": delta, "cap": cap, "location": location,
                               "baseline": baseline}}
    false = sum(len(alarms(s, options)) for s in single)
    delays, wrong = [], 0
    for s in multi:
        times = alarms(s, options)
        delays += [min(t - b for t in times if b <= t <= b + TOLERANCE) for b in TRUE
                   if any(b <= t <= b + TOLERANCE for t in times)]
        wrong += sum(not any(b <= t <= b + TOLERANCE for b in TRUE) for t in times)
    delay = f"{sum(delays) / len(delays):.1f}" if delays else "-"
    print(f"{baseline} {location} {threshold} {delta} {cap} | {false} ({false / hours:.2f}) | {len(delays)} of "
          f"{len(TRUE) * len(multi)} ({wrong}) | {delay}")
