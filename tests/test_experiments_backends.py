"""The backends give identical results for the same seeds: in-process, a local process pool, Ray."""
from __future__ import annotations

import pytest

from scl_framework.experiments.reproduce import reproduce


pytestmark = pytest.mark.slow  # every test here takes >= ~3 s: deselected by default

ORDERS = [("synthetic", "synthetic")]


def results(data: dict) -> tuple:
    rows = sorted(({k: v for k, v in r.items() if k != "wall_s"} for r in data["rows"]),
                  key=lambda r: (r["order"], r["method"]))
    return rows, data["significance"]


@pytest.fixture(scope="module")
def inline(tiny_job, tmp_path_factory):
    tracking = f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"
    job = tiny_job(tmp_path_factory.mktemp("inline"), tracking, orders=ORDERS, seeds=2)
    return tracking, results(reproduce(job))


def test_process_pool_matches_in_process(tiny_job, inline, tmp_path):
    tracking, expected = inline
    job = tiny_job(tmp_path, tracking, orders=ORDERS, seeds=2, workers=2)
    assert results(reproduce(job)) == expected


def test_ray_matches_in_process(tiny_job, inline, tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'scl-framework[ray]'")
    tracking, expected = inline
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        data = reproduce(tiny_job(tmp_path, tracking, orders=ORDERS, seeds=2, backend="ray"))
    finally:
        ray.shutdown()
    assert results(data) == expected
    assert data["backend"] == "ray"
