#!/usr/bin/env bash
# Fresh-machine main job: install the project and build the shipped sample data with the
# offline defaults into runs/sample-local (resumable: rerun to finish what is missing).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -e .
bash scripts/install_hand_model.sh .venv/bin/python
.venv/bin/textaff build data_samples/local --source local --out runs/sample-local "$@"
.venv/bin/textaff status runs/sample-local
