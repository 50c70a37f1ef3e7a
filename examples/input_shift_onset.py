"""Where ``input-shift`` places a move's onset, open loop, with and without the KS test's scaling.

    .venv/bin/python examples/input_shift_onset.py OUT SEEDS      # e.g. tune 3,4 (the tuning seeds)

Simulates (or reuses, under OUT) the boundary study's 120 s streams of square, obstacle and hall for
each seed, plays them in the study's four orders with each file's map, one map for the whole stream
and none, and runs ``input-shift`` alone on the inputs (``boundary_study.inputs_only``: no learning,
exact for ``input-shift`` alone). At each detection within 30 s of a move it asks for the onset, once
as shipped (each split's score times ``sqrt(n m / (n + m))``) and once unscaled, and prints per map mode
the onset minus the move (input-window time: a new place's first input window ends 2.8 s after the
move; anything from there to 5.8 s splits the two files' examples exactly in ``scl stream``).
"""
import dataclasses
import sys
from pathlib import Path

import numpy as np

from scl_framework.detectors.input_shift import InputShift, ks_statistics
from scl_framework.experiments import boundary_study as study
from scl_framework.experiments.grid import ORDERS
from scl_framework.sources.recorded import recorded_tasks

ENVS = ("hall", "obstacle", "square")


class Unscaled(InputShift):
    """``input-shift`` whose onset takes the split with the largest unscaled score."""

    def onset(self):
        if self._above < self.persist:
            return None
        times, rows = np.concatenate(self._times), np.concatenate(self._rows)
        rows = rows[:, rows.max(0) > rows.min(0)]
        earliest = self._last_check - self.recent_s - (self._above - 1) * self.check_s
        scored = []
        for split in np.unique(times[times > earliest + 1e-9]):
            later = times >= split - 1e-9
            if min(later.sum(), (~later).sum()) >= self.min_rows:
                statistic = ks_statistics(rows[~later], rows[later])
                scored.append((float(np.sort(statistic)[-self.top:].mean()), -split))
        return -max(scored)[1] if scored else None


class Onsets:
    """Wraps a detector and keeps its onset at each detection."""

    def __init__(self, inner):
        self.inner, self.onsets = inner, []

    def observe(self, observation):
        said = self.inner.observe(observation)
        if said:
            self.onsets.append(self.inner.onset())
        return said

    def reset(self):
        self.inner.reset()

    def statistics(self):
        return self.inner.statistics()


def main(out: Path, seeds: list[int]) -> None:
    offsets, cache = {}, {}
    for seed in seeds:
        files = study.simulate_streams(out, ENVS, seed, 120.0, None)
        union = out / "streams" / f"s{seed}" / f"union-{'-'.join(ENVS)}" / "map.yaml"
        for order in ORDERS:
            tracks = [files[env] / "tracks.csv" for env in order]
            for maps in study.MAP_MODES:
                segments, _ = recorded_tasks(tracks, study._maps(files, order, maps, union))
                segments = [dataclasses.replace(task, key=f"{path.resolve()}|{maps}")
                            for task, path in zip(segments, tracks)]
                for name, detector in (("scaled (shipped)", InputShift()), ("unscaled", Unscaled())):
                    recorded = Onsets(detector)
                    found, true, _ = study.inputs_only(segments, "lstm_grid", recorded, cache)
                    for move in true:
                        hits = [onset for at, onset in zip(found, recorded.onsets) if move <= at <= move + 30.0]
                        if hits:
                            offsets.setdefault((maps, name), []).append(hits[0] - move)
    print("| maps | onset score | moves found | onset - move (s): median, mean, range | in [2.8, 5.8] s |")
    print("|---|---|---|---|---|")
    for (maps, name), values in sorted(offsets.items()):
        v = np.asarray(values)
        exact = int(((v >= 2.8 - 1e-6) & (v <= 5.8 + 1e-6)).sum())
        print(f"| {maps} | {name} | {len(v)} | {np.median(v):.1f}, {v.mean():.1f}, {v.min():.1f}-{v.max():.1f} | "
              f"{exact}/{len(v)} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]), [int(s) for s in sys.argv[2].split(",")])
