#!/usr/bin/env bash
# The main job: set up if needed, train and evaluate on the default world, write the run's
# metrics, tables and pictures to runs/main/. Extra arguments go to `piano`'s run command.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/setup.sh"
cd "$PIANO_ROOT"
exec "$PIANO_ROOT/install/piano_bringup/lib/piano_bringup/piano" train room --training-agent planner \
  --episodes 100 --eval-episodes 3 --output runs/main "$@"
