#!/usr/bin/env bash
# Fresh-machine test command: create the venv if needed, install the project with its test
# extras, run the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]'
bash scripts/install_hand_model.sh .venv/bin/python
exec .venv/bin/python -m pytest -q "$@"
