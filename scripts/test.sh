#!/usr/bin/env bash
# The project's test command: set up from nothing if needed, lint, run every test.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$PIANO_ROOT"
ruff check .
python -m pytest -q "$@"
