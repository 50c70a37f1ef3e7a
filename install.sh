#!/usr/bin/env bash
# Creates ./.venv and installs scl-framework with its test extras into it.
# The README's Quickstart and .ci/run both use this, so they install the same thing.
# SCL_EXTRAS picks the extras (comma-separated, default "test"); CI uses SCL_EXTRAS=test,ray.
set -euo pipefail
cd "$(dirname "$0")"
extras="${SCL_EXTRAS:-test}"
python3 -m venv .venv
.venv/bin/pip install --quiet --upgrade pip
# The [tool.setuptools.package-dir] remap (strategies/ -> scl_framework.strategies, ...) makes
# setuptools install the editable package through a meta path finder, and it then always emits
# an InformationOnly "Editable installation." notice (the strict and compat editable modes emit
# their own instead; compat cannot serve the remap at all). Only that one message is ignored.
PYTHONWARNINGS="ignore:Editable installation:UserWarning" \
  .venv/bin/pip install --quiet -e ".[${extras}]"
