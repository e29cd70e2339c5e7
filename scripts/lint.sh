#!/usr/bin/env bash
# The static checks CI runs beside the tests (.ci/run): ruff (pyflakes + pycodestyle, settings in
# pyproject.toml) over the code, tests and benchmarks, and mypy over the package. Needs the venv
# that scripts/test.sh makes (ruff and mypy are in the test extras).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/ruff check src tests benchmarks scripts
.venv/bin/mypy
