#!/usr/bin/env bash
# Creates ./.venv and installs scl-framework with its test extras into it.
# The README's Quickstart and .ci/run both use this, so they install the same thing.
set -euo pipefail
cd "$(dirname "$0")"
python3 -m venv .venv
.venv/bin/pip install --quiet --upgrade pip
.venv/bin/pip install --quiet -e '.[test]'
