"""Boundary detectors: the built-ins, a|b, task-length bounds, map change, scores, bad names, entry points."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from scl_framework.core.errors import UnknownNameError, UserError
from scl_framework.core.map_change import map_change
from scl_framework.core.maps import OccupancyMap
from scl_framework.learning.boundary import BoundaryDetector, Observation
from scl_framework.detectors.error_drift import DriftOptions, ErrorDrift
from scl_framework.learning.boundary_factory import AnyOf, Bounded, build_detector, onset
from scl_framework.learning.boundary_scores import boundary_scores


def windows(errors, dt=0.2, start=0.0):
    """Observations of a task that began at ``start`` with these per-window errors."""
    return [Observation(time=start + k * dt, task_time=k * dt, error=e, n_errors=3) for k, e in enumerate(errors)]


def first_alarm(detector, observations):
    return next((o.time for o in observations if detector.observe(o)), None)


def test_fixed_ends_a_task_every_task_length_seconds():
    detector = build_detector("fixed", {"task_length": 4.0}, min_task_s=0, max_task_s=None)
    assert first_alarm(detector, windows([0.1] * 40)) == pytest.approx(4.0)


def test_error_drift_fires_soon_after_the_error_rises_and_never_on_a_fall_or_a_flat_signal():
    rng = np.random.default_rng(0)
    flat = 0.3 + 0.05 * rng.standard_normal(600)
    rise = np.concatenate([flat[:300], 0.8 + 0.05 * rng.standard_normal(300)])  # at 60 s
    fall = np.concatenate([0.8 + 0.05 * rng.standard_normal(300), flat[:300]])
    assert first_alarm(build_detector("error-drift", min_task_s=0), windows(flat)) is None
    assert first_alarm(build_detector("error-drift", min_task_s=0), windows(fall)) is None
    found = first_alarm(build_detector("error-drift", min_task_s=0), windows(rise))
    assert found is not None and 60.0 <= found <= 70.0
    adwin = build_detector("error-drift", options={"error-drift": {"method": "adwin"}}, min_task_s=0)
    found = first_alarm(adwin, windows(np.concatenate([rise, 0.8 + 0.05 * rng.standard_normal(300)])))
    assert found is not None and found >= 60.0  # ADWIN finds it too, later (docs/boundaries.md)
    assert first_alarm(build_detector("error-drift", options={"error-drift": {"method": "adwin"}}, min_task_s=0),
                       windows(fall)) is None


def test_error_drift_caps_each_block_so_a_burst_of_seconds_is_no_alarm_but_a_sustained_rise_is():
    rng = np.random.default_rng(1)
    base = 0.3 + 0.05 * rng.standard_normal(600)
    burst = base.copy()
    burst[300:315] = 1.3  # 3 s at a metre above the mean: two pedestrians' sharp swerves (docs/boundaries.md)
    uncapped = {"error-drift": {"cap": None}}
    assert first_alarm(build_detector("error-drift", options=uncapped, min_task_s=0), windows(burst)) is not None
    assert first_alarm(build_detector("error-drift", min_task_s=0), windows(burst)) is None
    sustained = base.copy()
    sustained[300:] += 1.0
    found = first_alarm(build_detector("error-drift", min_task_s=0), windows(sustained))
    assert found is not None and 60.0 <= found <= 70.0
    with pytest.raises(ValueError, match="cap"):
        build_detector("error-drift", options={"error-drift": {"cap": 0}}, min_task_s=0)


def test_error_drift_takes_the_median_prediction_so_two_swerving_pedestrians_of_five_are_no_move():
    rng = np.random.default_rng(2)

    def stream(large: int) -> list[Observation]:
        """60 s of five predictions per window near 0.1 m, then `large` of them at 1.2 m for 20 s."""
        rows = []
        for k in range(400):
            errors = 0.1 + 0.02 * rng.standard_normal(5)
            if k >= 300:
                errors[:large] = 1.2
            rows.append(Observation(time=k * 0.2, task_time=k * 0.2, error=float(errors.mean()), n_errors=5,
                                    errors=errors))
        return rows

    encounter, move = stream(2), stream(4)
    mean = {"error-drift": {"location": "mean"}}
    assert first_alarm(build_detector("error-drift", options=mean, min_task_s=0), encounter) is not None
    assert first_alarm(build_detector("error-drift", min_task_s=0), encounter) is None
    found = first_alarm(build_detector("error-drift", min_task_s=0), move)
    assert found is not None and 60.0 <= found <= 70.0


def test_error_drift_over_the_cv_baseline_ignores_what_raises_both_errors_and_finds_what_raises_the_models():
    rng = np.random.default_rng(4)

    def stream(model_rise: float, cv_rise: float) -> list[Observation]:
        """60 s of five predictions per window (model near 0.2 m, CV near 0.5 m), then 20 s raised by these."""
        rows = []
        for k in range(400):
            model, cv = 0.2 + 0.02 * rng.standard_normal(5), 0.5 + 0.02 * rng.standard_normal(5)
            if k >= 300:
                model, cv = model + model_rise, cv + cv_rise
            rows.append(Observation(time=k * 0.2, task_time=k * 0.2, error=float(model.mean()), n_errors=5,
                                    errors=model, baseline_errors=cv))
        return rows

    alone = {"error-drift": {"baseline": None}}
    scene = stream(1.0, 1.0)  # everyone turns at once: constant velocity is as wrong as the model
    assert first_alarm(build_detector("error-drift", options=alone, min_task_s=0), scene) is not None
    assert first_alarm(build_detector("error-drift", min_task_s=0), scene) is None
    found = first_alarm(build_detector("error-drift", min_task_s=0), stream(1.0, 0.0))  # a move
    assert found is not None and 60.0 <= found <= 70.0
    # without the baseline's errors (a driver that gives none, a model that does not learn): the error alone
    without = [Observation(o.time, o.task_time, o.error, n_errors=5, errors=o.errors) for o in scene]
    assert first_alarm(build_detector("error-drift", min_task_s=0), without) == first_alarm(
        build_detector("error-drift", options=alone, min_task_s=0), scene)
    with pytest.raises(ValueError, match="baseline"):
        build_detector("error-drift", options={"error-drift": {"baseline": "lstm"}}, min_task_s=0)


def test_error_drift_places_the_onset_where_the_rise_began_not_where_it_was_found():
    rng = np.random.default_rng(4)
    rise = np.r_[0.3 + 0.05 * rng.standard_normal(300), 0.8 + 0.05 * rng.standard_normal(300)]  # at 60 s
    for method, latest in (("page-hinkley", 61.2), ("adwin", 64.0)):
        detector = ErrorDrift(DriftOptions(method=method, baseline=None))
        assert detector.onset() is None
        found = first_alarm(detector, windows(rise))
        assert found is not None and 59.0 <= detector.onset() <= latest < found, method
    flat = ErrorDrift(DriftOptions(baseline=None))
    assert first_alarm(flat, windows(rise[:300])) is None and flat.onset() is None
    copy = ErrorDrift(DriftOptions(baseline=None))  # a checkpoint keeps where each block began
    detector = ErrorDrift(DriftOptions(baseline=None))
    observations = windows(rise)
    for o in observations[:310]:
        detector.observe(o)
    copy.load_state_dict(detector.state_dict())
    assert first_alarm(copy, observations[310:]) == first_alarm(detector, observations[310:])
    assert copy.onset() == detector.onset()


def test_error_drift_state_round_trips():
    detector = build_detector("error-drift", min_task_s=0)
    rng = np.random.default_rng(3)
    observations = [Observation(o.time, o.task_time, o.error, n_errors=3, errors=o.error + 0.05 * rng.standard_normal(3))
                    for o in windows(np.r_[np.full(300, 0.3), np.full(300, 0.9)])]
    for o in observations[:312]:  # mid-block: its per-prediction errors so far are state too
        detector.observe(o)
    copy = build_detector("error-drift", min_task_s=0)
    copy.load_state_dict(detector.state_dict())
    said = [detector.observe(o) for o in observations[312:]]
    assert [copy.observe(o) for o in observations[312:]] == said and any(said)


class Once:
    """Fires once, at ``at`` seconds of task time."""

    def __init__(self, at: float) -> None:
        self.at, self.fired = at, False

    def observe(self, observation):
        hit = not self.fired and observation.task_time >= self.at
        self.fired |= hit
        return hit

    def reset(self):
        self.fired = False

    def state_dict(self):
        return {"fired": self.fired}

    def load_state_dict(self, state):
        self.fired = state["fired"]


def test_every_registered_detector_and_the_wrappers_satisfy_the_protocol():
    from scl_framework.core import registry

    names = registry.names("detectors")
    assert {"fixed", "error-drift", "map-change"} <= set(names)
    for name in names:
        built = build_detector(name, {"task_length": 10.0})
        assert isinstance(built, BoundaryDetector) and isinstance(built.detector, BoundaryDetector), name
        saved = built.state_dict()
        built.load_state_dict(saved)  # a checkpoint's round trip
        assert built.state_dict() == saved, name
    assert isinstance(AnyOf([build_detector(n).detector for n in ("fixed", "map-change")]), BoundaryDetector)


def test_a_or_b_fires_when_either_does_and_every_part_sees_every_window():
    either = AnyOf([Once(3.0), Once(1.0)])
    assert first_alarm(either, windows([0.1] * 30)) == pytest.approx(1.0)
    assert either.parts[0].fired is False
    assert first_alarm(either, windows([0.1] * 30, start=6.0)) == pytest.approx(6.0 + 3.0)  # the other part later


def test_bounds_suppress_short_tasks_and_force_long_ones():
    assert first_alarm(Bounded(Once(1.0), min_task_s=5.0, max_task_s=None), windows([0.1] * 100)) is None
    forced = Bounded(Once(99.0), min_task_s=0.0, max_task_s=8.0)
    assert first_alarm(forced, windows([0.1] * 100)) == pytest.approx(8.0) and forced.forced == 1
    with pytest.raises(UserError, match="0 <= min <= max"):
        Bounded(Once(1.0), min_task_s=10.0, max_task_s=5.0)


class Late(Once):
    """Fires once at ``at`` seconds of task time and says the change began at ``began`` (stream seconds)."""

    def __init__(self, at: float, began: float | None) -> None:
        super().__init__(at)
        self.began = began

    def onset(self):
        return self.began


def test_the_onset_is_the_earliest_of_the_parts_that_fired_kept_past_the_minimum_task_length():
    assert onset(Once(1.0)) is None  # a detector without onsets: the boundary stays where it was said
    either = AnyOf([Late(3.0, 1.0), Late(5.0, 0.5), Once(3.0)])
    assert first_alarm(either, windows([0.1] * 30)) == pytest.approx(3.0) and either.onset() == 1.0
    bounded = Bounded(Late(9.0, 2.0), min_task_s=5.0, max_task_s=None)
    assert first_alarm(bounded, windows([0.1] * 100, start=10.0)) == pytest.approx(19.0)
    assert bounded.onset() == pytest.approx(10.0 + 5.0)  # never a task shorter than the minimum
    forced = Bounded(Late(99.0, 2.0), min_task_s=0.0, max_task_s=8.0)
    assert first_alarm(forced, windows([0.1] * 100)) == pytest.approx(8.0) and forced.onset() is None


def test_map_change_is_the_jaccard_distance_of_occupied_cells_and_the_detector_thresholds_it():
    a = np.zeros((20, 20), bool)
    a[5:10, 5:10] = True
    b = a.copy()
    b[5:10, 10:15] = True  # twice the obstacle: half the occupied cells are new
    first = OccupancyMap(a, 0.1)
    assert map_change(first, first) == 0.0 and map_change(first, OccupancyMap(a.copy(), 0.1)) == 0.0
    assert map_change(first, OccupancyMap(b, 0.1)) == pytest.approx(0.5)
    elsewhere = OccupancyMap(a, 0.1, origin=(50.0, 50.0))  # the same shape in another place
    assert map_change(first, elsewhere) == pytest.approx(1.0)
    detector = build_detector("map-change", min_task_s=0)
    assert not detector.observe(Observation(0.0, 0.0, map_change=0.05))
    assert detector.observe(Observation(0.2, 0.2, map_change=0.5))


def test_scores_count_delays_misses_and_false_alarms():
    scores = boundary_scores([10.0, 125.0, 300.0], [120.0, 240.0], stream_s=360.0, tolerance_s=30.0)
    assert scores["delays_s"] == [5.0, None]
    assert scores["missed"] == 1 and scores["false_alarms"] == 2
    assert scores["false_alarms_per_hour"] == pytest.approx(2 / 0.1)
    # a detection after the next true boundary belongs to that one, not to the earlier
    assert boundary_scores([241.0], [120.0, 240.0], 360.0)["delays_s"] == [None, 1.0]


@pytest.mark.parametrize("spec", ["nope", "fixed|nope", "error-drift|"])
def test_a_bad_boundaries_value_is_a_one_line_error_naming_it(spec):
    with pytest.raises(UserError) as info:
        build_detector(spec)
    message = str(info.value)
    assert "\n" not in message and spec in message


def test_scl_stream_with_a_bad_boundaries_value_fails_in_one_line_before_reading_files(capsys):
    from scl_framework.cli.main import main

    code = main(["stream", "--tracks", "missing.csv", "--boundaries", "error-drift|nope", "--predictor", "cv",
                 "--strategy", "vanilla"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "'nope'" in err and "'error-drift|nope'" in err and "known: files, error-drift, fixed, input-shift, map-change" in err


def test_detector_flags_need_a_detector(capsys):
    from scl_framework.cli.main import main

    assert main(["stream", "--tracks", "a.csv", "--adapt-every", "5", "--predictor", "cv", "--strategy", "vanilla"]) == 2
    assert "--adapt-every needs a boundary detector" in capsys.readouterr().err


THROWAWAY = '''
class EveryFive:
    """A third-party detector: a boundary every 5 s of task time."""

    def __init__(self, task_length=200.0):
        self.task_length = task_length

    def observe(self, observation):
        return observation.task_time >= 5.0

    def reset(self):
        pass

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass
'''


def install_throwaway_detector(root):
    (root / "fivedetector.py").write_text(THROWAWAY)
    info = root / "fivedetector-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fivedetector\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[scl_framework.detectors]\nevery-five = fivedetector:EveryFive\n")
    return {**os.environ, "PYTHONPATH": str(root), "MLFLOW_DISABLE_TELEMETRY": "true", "OMP_NUM_THREADS": "1"}


def test_a_detector_from_a_throwaway_package_is_found_through_its_entry_point_and_used_by_name(tmp_path):
    env = install_throwaway_detector(tmp_path)
    code = ("import json\n"
            "from scl_framework.core import registry\n"
            "from scl_framework.learning.boundary import Observation\n"
            "from scl_framework.learning.boundary_factory import build_detector\n"
            "d = build_detector('every-five|map-change', {'task_length': 40.0}, min_task_s=0)\n"
            "hits = [o for o in range(60) if d.observe(Observation(o * 0.2, o * 0.2))]\n"
            "print(json.dumps({'names': registry.names('detectors'), 'first': hits[0] * 0.2,"
            " 'kind': type(d.detector.parts[0]).__module__}))\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    found = json.loads(out.stdout)
    assert "every-five" in found["names"] and found["kind"] == "fivedetector"
    assert found["first"] == pytest.approx(5.0)


@pytest.mark.slow
def test_scl_stream_uses_the_throwaway_detector_by_name(tmp_path, write_stream):
    env = install_throwaway_detector(tmp_path)
    write_stream(tmp_path / "a.csv", "straight", 40.0)
    write_stream(tmp_path / "b.csv", "circles", 40.0)
    out = subprocess.run([sys.executable, "-m", "scl_framework.cli.main", "stream", "--tracks", "a.csv,b.csv",
                          "--boundaries", "every-five", "--min-task-length", "0", "--predictor", "cv",
                          "--strategy", "vanilla", "--json", "r.json", "--tracking-uri",
                          f"sqlite:///{tmp_path / 'mlflow.db'}"],
                         env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["boundary_detector"] == "every-five"
    # the first task cannot end before its first example is known (5.8 s: a 2.8 s window and 3 s of
    # hindsight); after that, every 5 s as the detector says
    found = result["boundaries"]
    assert found[0] == pytest.approx(5.8) and all(math.isclose(b - a, 5.0, abs_tol=1e-6) for a, b in zip(found, found[1:]))
    assert result["true_boundaries"] == [32.0]
