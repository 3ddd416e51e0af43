#!/usr/bin/env bash
# Set the project up from nothing, idempotently: .venv with the pinned requirements,
# then `colcon build` of every package into ./install. Re-runs only what changed.
# Source it (`. scripts/setup.sh`) to get the environment, or run it to just build.
PIANO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$PIANO_ROOT/.venv"

_piano_setup() (
  # A subshell: its options and cd stay here, so sourcing this file leaves the caller's shell as it was.
  set -euo pipefail
  cd "$PIANO_ROOT"
  local req_hash src_hash
  req_hash=$(sha256sum requirements.txt | cut -d' ' -f1)
  if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$VENV/.requirements.sha256" 2>/dev/null)" != "$req_hash" ]; then
    echo "setup: creating $VENV and installing requirements.txt" >&2
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -r requirements.txt >log/pip-install.txt 2>&1 \
      || { echo "setup: pip install failed, see log/pip-install.txt" >&2; tail -20 log/pip-install.txt >&2; exit 1; }
    # The rosidl wheels' CMake files name their builder's Python; point them at this venv's.
    "$VENV/bin/python" scripts/fix_wheel_cmake.py "$VENV"
    echo "$req_hash" > "$VENV/.requirements.sha256"
  fi
  # colcon builds our ament_python packages with setuptools' develop command, which setuptools 80 and
  # later no longer carry whole; the deep-RL extra (torch wants setuptools >= 77) upgrades it. Put the
  # pinned one back (torch runs with it: only its C++-extension builder would want the newer one).
  local pinned
  pinned=$(sed -n 's/^setuptools==//p' requirements.txt)
  if [ -n "$pinned" ] && [ "$("$VENV/bin/python" -c 'import importlib.metadata as m; print(m.version("setuptools"))')" != "$pinned" ]; then
    echo "setup: restoring setuptools==$pinned (colcon's build needs it)" >&2
    "$VENV/bin/pip" install -q "setuptools==$pinned" >>log/pip-install.txt 2>&1 \
      || { echo "setup: pip install setuptools==$pinned failed, see log/pip-install.txt" >&2; exit 1; }
  fi
  # Stand-ins (shims/) for ROS packages the wheels lack, built only where none is installed: a real
  # ROS install's own tf2_msgs is never shadowed. Looked for without this workspace's install/.
  local paths="src bringup"
  if ! PYTHONPATH="$(printf '%s' "${PYTHONPATH:-}" | tr ':' '\n' | grep -v "^$PIANO_ROOT/install" | paste -sd:)" \
      "$VENV/bin/python" -c "import tf2_msgs.msg" 2>/dev/null; then
    paths="$paths shims"
  fi
  src_hash=$( (echo "$paths"; find $paths -type f \( -name '*.py' -o -name '*.xml' -o -name '*.cfg' -o -name '*.yaml' \
             -o -name '*.pgm' -o -name '*.png' -o -name '*.json' -o -name '*.msg' -o -name 'CMakeLists.txt' \
             -o -name 'piano*' -o -path '*/resource/*' \) \
             -not -path '*/__pycache__/*' -print0 | sort -z | xargs -0 sha256sum) | sha256sum | cut -d' ' -f1)
  if [ ! -f install/setup.bash ] || [ "$(cat install/.source.sha256 2>/dev/null)" != "$src_hash" ]; then
    echo "setup: colcon build" >&2
    "$VENV/bin/python" scripts/prune_install.py install $paths
    # Built in place (no rm -rf): commands running from install/ meanwhile keep working.
    command -v cmake >/dev/null && command -v cc >/dev/null \
      || { echo "setup: the message package needs cmake and a C compiler (apt-get install cmake g++)" >&2; exit 1; }
    # ament_cmake and the rosidl generators are wheels in the venv: CMake finds them there.
    PATH="$VENV/bin:$PATH" CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}" \
      AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" "$VENV/bin/colcon" --log-base log build --base-paths $paths \
      --build-base build --install-base install >log/colcon-build.txt 2>&1 \
      || { echo "setup: colcon build failed, see log/colcon-build.txt" >&2; tail -20 log/colcon-build.txt >&2; exit 1; }
    echo "$src_hash" > install/.source.sha256
  fi
)

mkdir -p "$PIANO_ROOT/log"
exec 9>"$PIANO_ROOT/.setup.lock"
flock 9
_piano_setup || { flock -u 9; echo "setup: failed" >&2; return 1 2>/dev/null || exit 1; }
flock -u 9

# The environment of a sourced ROS 2 workspace, without a system ROS: the venv holds the
# Jazzy wheels (message definitions under .venv/share), install/ holds our packages.
export PATH="$VENV/bin:$PATH"
export VIRTUAL_ENV="$VENV"
case $- in *u*) _piano_nounset=1 ;; *) _piano_nounset= ;; esac
set +u  # colcon's setup.bash reads unset variables
# shellcheck disable=SC1091
. "$PIANO_ROOT/install/setup.bash"
[ -n "$_piano_nounset" ] && set -u
unset _piano_nounset
export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$VENV"
export PIANO_ROOT
