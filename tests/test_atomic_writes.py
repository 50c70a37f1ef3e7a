"""Every file is written by the one atomic writer (scl_framework/core/atomic.py), and a kill in the
middle of a predictor's save leaves its previous file whole."""
from __future__ import annotations

import ast
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from scl_framework.core.atomic import write_atomic

ROOT = Path(__file__).resolve().parents[1]
WRITER = ROOT / "scl_framework" / "core" / "atomic.py"
SMALL = dict(ego=4, grid=4, social=4, joint=8, head=8)


def _renames(tree: ast.AST):
    """``torch.save(...)``, ``os.replace/rename(...)``, one-argument ``x.replace(y)`` / ``x.rename(y)``
    (``Path.replace``: ``str.replace`` takes two arguments, ``dataclasses.replace`` keywords), and
    files written in place (``write_text``, ``write_bytes``, ``savefig``, ``open`` for writing)."""
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
            continue
        owner = node.func.value.id if isinstance(node.func.value, ast.Name) else None
        name = node.func.attr
        if (owner, name) in {("torch", "save"), ("os", "replace"), ("os", "rename")}:
            yield node.lineno, f"{owner}.{name}"
        elif name in ("replace", "rename") and owner not in ("os", "dataclasses") and len(node.args) == 1 \
                and not node.keywords:
            yield node.lineno, f".{name}"
        elif name in ("write_text", "write_bytes", "savefig"):
            yield node.lineno, f".{name}"
        elif name == "open" and any(isinstance(a, ast.Constant) and str(a.value)[:1] in "wax" for a in node.args):
            yield node.lineno, ".open for writing"
    for node in ast.walk(tree):  # the builtin open(path, "w")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "open" and any(
                isinstance(a, ast.Constant) and str(a.value)[:1] in "wax" for a in node.args[1:2]):
            yield node.lineno, "open for writing"


def test_no_file_is_written_or_renamed_outside_the_atomic_writer():
    found = []
    for folder, _, files in os.walk(ROOT / "scl_framework", followlinks=True):
        for name in files:
            path = Path(folder) / name
            if name.endswith(".py") and path.resolve() != WRITER.resolve():
                found += [f"{path.relative_to(ROOT)}:{line}: {what}" for line, what in _renames(ast.parse(path.read_text()))]
    assert not found, "write through scl_framework.core.atomic instead:\n" + "\n".join(found)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = write_atomic(tmp_path / "a.txt", "old")

    def half_then_fail(stream):
        stream.write(b"ne")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomic(target, half_then_fail)
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["a.txt"]


CHILD = """
import os, signal, sys, torch
from scl_framework.predictors.lstm_grid import LSTMGrid
real = torch.save
def killed_half_way(value, stream):  # half of the new file on disk, then SIGKILL
    import io
    buffer = io.BytesIO()
    real(value, buffer)
    stream.write(buffer.getvalue()[: len(buffer.getvalue()) // 2])
    stream.flush()
    os.kill(os.getpid(), signal.SIGKILL)
torch.manual_seed(1)
model = LSTMGrid(None, **{small})
torch.save = killed_half_way
model.save(sys.argv[1], note="new")
"""


def test_a_predictor_save_killed_mid_write_leaves_the_old_file(tmp_path):
    from scl_framework.predictors.lstm_grid import LSTMGrid

    torch.manual_seed(0)
    old = LSTMGrid(None, **SMALL)
    path = old.save(tmp_path / "model.pt", note="old")
    child = subprocess.run([sys.executable, "-c", textwrap.dedent(CHILD).format(small=SMALL), str(path)],
                           capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert child.returncode == -9, child.stderr
    assert any(name.endswith(".tmp") for name in os.listdir(tmp_path)), "the kill did not land mid-write"
    loaded = LSTMGrid(path)
    assert torch.load(path, weights_only=True)["meta"] == {"note": "old"}
    for key, value in old.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key
