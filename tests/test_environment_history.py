"""Renamed environments give the streams their old names gave, bit for bit: ``square-ring``,
``obstacle-walled`` and ``hall-lanes`` those of the first round's ``square``, ``obstacle`` and ``hall``,
``square-open`` and ``obstacle-wide`` those of the third round's ``square`` and ``obstacle``.

The digests are of the tracks.csv that ``scl simulate --env E [--agents 10] --duration 20 --seed S``
wrote at commit 1a0840c (first round; and one with the sensor on, which wraps the stream in the CLI)
and at 6ac8b96 (third round).
"""
from __future__ import annotations

import hashlib

import pytest

from scl_framework.cli.main import main

OLD_STREAMS = [  # (environment, agents, seed, sha256 of tracks.csv)
    ("square-ring", None, 0, "ed80db0225ef6a6babf638460c9eab5c08d1230f63a13ded2a4c27926bab764c"),
    ("square-ring", None, 3, "8c335dc845c75168b877933df38869f365ef5bd72087ebbb9388b0888cc13db5"),
    ("square-ring", 10, 0, "13a222eee78daaf37cf7fb02ab66f84f7a67447c28b685ba8cbabb5856d6c710"),
    ("obstacle-walled", None, 0, "6b215fcf2c7cf72eacc6198d6be499e300f33498929ea2554633c569fe43a890"),
    ("obstacle-walled", None, 3, "e4238d7207e610ed5420d5b55d4e1a73687e05b39067ec1b57e7d38c13adfff9"),
    ("obstacle-walled", 10, 0, "ed076a7149c91c6ff7af07dadb307dbefa62e59be1f185616c3f94a3579204b2"),
    ("hall-lanes", None, 0, "20d1a29824afdac71b7268c70601e8069878d89d09aabd2d0bbb6432f49c549a"),
    ("hall-lanes", None, 3, "8a89b3f4533aefb2e45e99acc93e0cc58348ff29cfec9b256ec04b9dc689bd07"),
    ("hall-lanes", 10, 0, "fbb9154233b5dcc13367bb6a48e49cbc0cde7a7035625ed8b5b8eefd9c0087e0"),
    ("square-open", None, 0, "9b9234bf87b8b19af17d4e6e4c0fbb97aa069e6600e954223dd719fc42498d10"),
    ("square-open", None, 3, "c5c1ac469976ab0b2f5902719030cbf5f559aedf426567f2bde16a6cf13ac6a7"),
    ("square-open", 10, 0, "cb42b0e89692b8050c3b894553ced56600a550b6e8bf338b405ed884cd56339a"),
    ("obstacle-wide", None, 0, "c441ef552fb61160c8781427a3efa4bbe5416fbe9fc423b78a2005d82af22ae9"),
    ("obstacle-wide", None, 3, "86b45ffd6187752dcfc11b3dcf444865e437dfdf37626fadf0971c05cd5f82c6"),
    ("obstacle-wide", 10, 0, "f5d974102410b06535578402b278384ddfcf9cf99f33eba7633eaf4e98dbd6a2"),
]


def _digest(tmp_path, env: str, agents: int | None, seed: int, *extra: str) -> str:
    args = ["simulate", "--env", env, "--duration", "20", "--seed", str(seed), "--out", str(tmp_path), *extra]
    if agents is not None:
        args += ["--agents", str(agents)]
    assert main(args) == 0
    return hashlib.sha256((tmp_path / "tracks.csv").read_bytes()).hexdigest()


@pytest.mark.parametrize("env,agents,seed,digest", OLD_STREAMS)
def test_renamed_environments_give_the_old_streams(tmp_path, env, agents, seed, digest):
    assert _digest(tmp_path, env, agents, seed) == digest


def test_renamed_environment_with_sensor_gives_the_old_stream(tmp_path):
    digest = _digest(tmp_path, "obstacle-walled", None, 1, "--position-noise", "0.05", "--velocity-noise", "0.1",
                     "--loss-rate", "0.05")
    assert digest == "8ab075919130e68a0808c631cbf4d420cb16d6b63d1b10aa666bb64df15fb352"


@pytest.mark.parametrize("new,old", [("square", "square-ring"), ("obstacle", "obstacle-walled"), ("hall", "hall-lanes"),
                                     ("square", "square-open"), ("obstacle", "obstacle-wide")])
def test_the_paper_environments_are_new_streams(tmp_path, new, old):
    assert _digest(tmp_path / "new", new, None, 0) != _digest(tmp_path / "old", old, None, 0)
