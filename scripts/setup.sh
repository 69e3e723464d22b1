#!/usr/bin/env bash
# Set up lfo on a fresh machine: a venv at .venv/, the pinned packages, and the three ROS packages.
#   scripts/setup.sh          runtime dependencies
#   scripts/setup.sh --dev    plus the test-only ones (pytest, ruff, mcap-ros2-support, websockets, torch CPU)
# Then builds the typed interfaces (src/lfo_interfaces, tf2_msgs if missing) into .venv: scripts/build_interfaces.sh.
# Idempotent: re-running only reinstalls our own three packages (seconds); the interface build is skipped
# while its inputs are unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."

req=requirements.txt
[ "${1:-}" = "--dev" ] && req=requirements-dev.txt

pick_python() {
  for c in "${LFO_PYTHON:-}" python3.11 python3; do
    [ -n "$c" ] || continue
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
      echo "$c"; return 0
    fi
  done
  echo "lfo needs Python 3.11 (the ros-jazzy wheels are built for it); set LFO_PYTHON" >&2
  return 1
}

# pip, minus the noise of this machine's local-index warnings; its exit status is kept.
quiet_pip() {
  local log; log=$(mktemp)
  if ! .venv/bin/python -m pip -q --disable-pip-version-check "$@" >"$log" 2>&1; then
    grep -v '^WARNING: Location' "$log" >&2; rm -f "$log"; return 1
  fi
  rm -f "$log"
}

if [ ! -x .venv/bin/python ]; then
  py=$(pick_python)
  echo "[setup] creating .venv with $py"
  "$py" -m venv .venv
fi

stamp=".venv/.lfo-$(cat "$req" requirements.txt | sha256sum | cut -c1-16)"
if [ ! -e "$stamp" ]; then
  echo "[setup] installing pinned packages from $req (first run takes a minute)"
  quiet_pip install -r "$req"
  .venv/bin/python -c 'import rclpy, numpy, mcap, rosbags, sklearn' # fail loudly if the install did not take
  touch "$stamp"
fi

# Needs cmake and a C/C++ compiler (the first build takes about half a minute); fails loudly without them.
bash scripts/build_interfaces.sh

echo "[setup] installing lfo_msgs_py, lfo_sim, lfo_learner into .venv"
rm -rf src/*/build src/*/*.egg-info  # a stale setuptools build dir would put deleted modules back
quiet_pip install --no-deps --no-build-isolation --force-reinstall src/lfo_msgs_py src/lfo_sim src/lfo_learner
.venv/bin/python -c 'import lfo_msgs_py, lfo_sim, lfo_learner'
echo "[setup] done: activate with 'source .venv/bin/activate' (puts lfo, simulator, expert, recorder, player, learner on PATH)"
