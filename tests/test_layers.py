"""The layer contract in pyproject.toml ([tool.importlinter]) holds, and it can fail.

lint-imports (grimp) finds a package's modules by walking its folder; the extension packages live in
the top-level strategies/, predictors/, plugins/ and environments/ and are linked into
scl_framework/ (symlinks), so lint-imports at the repository root sees every module as it installs.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = ROOT / "pyproject.toml"
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def module_count(where: Path) -> int:
    return sum(name.endswith(".py") for _, _, files in os.walk(where / "scl_framework", followlinks=True)
               for name in files)


def lint_imports(config: Path) -> subprocess.CompletedProcess:
    # --no-cache: nothing written beside the code; COLUMNS: rich does not wrap the report
    return subprocess.run([str(LINT_IMPORTS), "--no-cache", "--no-logo", str(config)], cwd=ROOT,
                          capture_output=True, text=True, env={**os.environ, "COLUMNS": "200"}, timeout=120)


def toml_config(importlinter: dict) -> str:
    """[tool.importlinter] as TOML text (strings and lists of strings: JSON's quoting is TOML's)."""
    lines = ["[tool.importlinter]"]
    lines += [f"{key} = {json.dumps(value)}" for key, value in importlinter.items() if key != "contracts"]
    for contract in importlinter["contracts"]:
        lines += ["", "[[tool.importlinter.contracts]]"]
        lines += [f"{key} = {json.dumps(value)}" for key, value in contract.items()]
    return "\n".join(lines) + "\n"


def test_the_layer_contract_is_kept():
    done = lint_imports(PYPROJECT)
    assert done.returncode == 0, f"lint-imports failed:\n{done.stdout}\n{done.stderr}"
    assert "0 broken" in done.stdout, done.stdout
    # every module was analysed, the remapped extension packages' too
    assert f"Analyzed {module_count(ROOT)} files" in done.stdout, done.stdout


def test_the_layer_contract_can_fail(tmp_path):
    importlinter = tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]
    [contract] = [c for c in importlinter["contracts"] if c["type"] == "layers"]
    layers = contract["layers"]
    assert layers[0] == "scl_framework.cli" and layers[-1] == "scl_framework.core"
    contract["layers"] = [layers[-1], *layers[1:-1], layers[0]]  # core on top, cli at the bottom
    inverted = tmp_path / "inverted.toml"
    inverted.write_text(toml_config(importlinter))
    done = lint_imports(inverted)
    assert done.returncode != 0, f"an inverted contract was kept:\n{done.stdout}\n{done.stderr}"
    assert "BROKEN" in done.stdout and "1 broken" in done.stdout, done.stdout + done.stderr
    assert "scl_framework.cli" in done.stdout, done.stdout


def test_every_remapped_extension_package_is_linked_into_the_package():
    package_dir = tomllib.loads(PYPROJECT.read_text())["tool"]["setuptools"]["package-dir"]
    for name, folder in package_dir.items():
        if name != "scl_framework":
            link = ROOT.joinpath(*name.split("."))
            assert link.is_symlink() and link.resolve() == (ROOT / folder).resolve(), name


def test_the_no_circle_contract_is_there_and_can_fail(tmp_path):
    importlinter = tomllib.loads(PYPROJECT.read_text())["tool"]["importlinter"]
    [contract] = [c for c in importlinter["contracts"] if c["type"] == "acyclic_siblings"]
    assert contract["ancestors"] == ["scl_framework"]
    package = tmp_path / "circled"
    (package / "inner").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "inner" / "__init__.py").write_text("")
    (package / "inner" / "a.py").write_text("from circled.inner import b\n")
    (package / "inner" / "b.py").write_text("def f():\n    from circled.inner import a\n")  # a lazy import counts
    config = tmp_path / "circled.toml"
    config.write_text(toml_config({"root_package": "circled", "contracts": [{**contract, "ancestors": ["circled"]}]}))
    done = subprocess.run([str(LINT_IMPORTS), "--no-cache", "--no-logo", str(config)], cwd=tmp_path,
                          capture_output=True, text=True, env={**os.environ, "COLUMNS": "200", "PYTHONPATH": str(tmp_path)},
                          timeout=120)
    assert done.returncode != 0 and "BROKEN" in done.stdout, done.stdout + done.stderr
    assert "circled.inner" in done.stdout, done.stdout
