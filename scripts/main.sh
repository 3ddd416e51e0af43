#!/usr/bin/env bash
# The main job: set up if needed, then run the node graph (one process per node) on the default
# world `room`: training episodes, greedy evaluation, metrics, tables and pictures in runs/main/.
# Extra arguments go to `piano run` (e.g. --composed, --episodes 100).
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$PIANO_ROOT"
exec "$PIANO_ROOT/install/piano_bringup/lib/piano_bringup/piano" run room --training-agent planner \
  --intermediate-agent tabu --episodes 30 --eval-episodes 1 --output runs/main "$@"
