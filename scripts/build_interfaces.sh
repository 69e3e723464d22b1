#!/usr/bin/env bash
# Build the rosidl interface packages into the venv, so `from lfo_interfaces.msg import ActionDistribution`
# (and `import tf2_msgs.msg`) work from .venv/bin/python with nothing sourced.
#   scripts/build_interfaces.sh      called by scripts/setup.sh after the pinned runtime installs
#
# What and why:
# - src/lfo_interfaces always; the vendored src/third_party/tf2_msgs only when the environment has no
#   tf2_msgs (the PyPI ROS wheels ship none; a ROS install does, and must never be shadowed).
# - The build tools are the pinned wheels of requirements-build.txt (ament_cmake, rosidl generators, colcon)
#   plus the system's cmake and C/C++ compiler.
# - The wheels' CMake export files name the include dirs of the machine that built them
#   (/opt/python/cp311-cp311/...); CMake refuses imported targets with non-existent paths, so they are
#   rewritten to this venv's Python and numpy include dirs (idempotent: a patched file has no such path).
# - colcon installs with --merge-install straight into the venv prefix, the layout the ROS wheels use: the
#   typesupport libraries land in <venv>/lib, which the wheels' bootstrapper (ros_wheels_bootstrapper.pth)
#   puts on LD_LIBRARY_PATH of every venv Python process, the Python package in the venv's site-packages, and
#   share/<pkg>/msg/*.msg (found by lfo_learner.bag.msgdefs and the ament index under sys.prefix).
# - A stamp of the inputs (pins, package sources, this script) skips the whole step when nothing changed, so
#   re-running setup is fast. Any failure stops with a message naming the step; nothing is half-stamped.
set -euo pipefail
cd "$(dirname "$0")/.."

venv=${LFO_VENV:-.venv}
venv=$(cd "$venv" 2>/dev/null && pwd) || { echo "[interfaces] no venv at ${LFO_VENV:-.venv}: run scripts/setup.sh" >&2; exit 1; }
py="$venv/bin/python"
work="$venv/.lfo-interfaces-build"      # build and log dirs (go with the venv: a fresh venv rebuilds)
pkgs=(src/lfo_interfaces)

die() { echo "[interfaces] error: $*" >&2; exit 1; }

[ -x "$py" ] || die "$py not found: run scripts/setup.sh"
for tool in cmake cc c++; do
  command -v "$tool" >/dev/null 2>&1 || die "'$tool' not found: the interface build needs cmake and a C/C++ compiler (Debian: apt-get install cmake g++)"
done

# tf2_msgs: ours to build only if the environment does not provide it, or if what it has is our own build.
vendored_marker=share/tf2_msgs/lfo-vendored
if [ -e "$venv/$vendored_marker" ] || ! "$py" -c 'import tf2_msgs.msg' >/dev/null 2>&1; then
  pkgs+=(src/third_party/tf2_msgs)
fi

inputs_hash() {
  { cat requirements-build.txt scripts/build_interfaces.sh; echo "${pkgs[*]}"
    find "${pkgs[@]}" -type f -print0 | sort -z | xargs -0 sha256sum; } | sha256sum | cut -c1-16
}
stamp="$venv/.lfo-interfaces-stamp-$(inputs_hash)"

check_import() {
  # Import, and a CDR round trip, which loads the Fast DDS typesupport library the way rmw does.
  "$py" - <<'EOF'
from rclpy.serialization import deserialize_message, serialize_message
from lfo_interfaces.msg import ActionDistribution, Belief
import tf2_msgs.msg

msg = ActionDistribution(action_names=["up", "stand"], probabilities=[0.25, 0.75], chosen=1, chosen_name="stand")
back = deserialize_message(serialize_message(msg), ActionDistribution)
assert back == msg, (back, msg)
assert deserialize_message(serialize_message(Belief(labels=["c0"], probabilities=[1.0])), Belief).labels == ["c0"]
assert deserialize_message(serialize_message(tf2_msgs.msg.TFMessage()), tf2_msgs.msg.TFMessage).transforms == []
EOF
}

if [ -e "$stamp" ] && check_import >/dev/null 2>&1; then
  echo "[interfaces] lfo_interfaces up to date (inputs unchanged)"
  exit 0
fi

start=$(date +%s)
echo "[interfaces] building ${pkgs[*]#src/} into $venv"

log=$(mktemp)
trap 'rm -f "$log"' EXIT
"$py" -m pip -q --disable-pip-version-check install -r requirements-build.txt >"$log" 2>&1 \
  || { grep -v '^WARNING: Location' "$log" >&2; die "installing requirements-build.txt failed"; }
[ -x "$venv/bin/colcon" ] || die "colcon is not in $venv/bin after installing requirements-build.txt"

# Rewrite the wheel-build machine's include paths in the installed CMake exports (see the header).
"$py" - "$venv" <<'EOF' || die "patching the CMake export files under $venv/share/*/cmake failed"
import re
import sys
import sysconfig
from pathlib import Path

import numpy

venv = Path(sys.argv[1])
py_inc = sysconfig.get_paths()["include"]
np_inc = numpy.get_include()
for d in (py_inc, np_inc):
    if not Path(d, "Python.h" if d == py_inc else "numpy").exists():
        sys.exit(f"[interfaces] error: {d} lacks its headers (Python development headers are needed)")
foreign = re.compile(r"/opt/python/cp3\d+-cp3\d+/[^;\"\s]*")


def local(m: re.Match) -> str:
    path = m.group(0)
    if path.endswith("numpy/_core/include") or path.endswith("numpy/core/include"):
        return np_inc
    if re.search(r"/include/python3\.\d+$", path):
        return py_inc
    sys.exit(f"[interfaces] error: unknown build-machine path {path} in a CMake export: extend the patch")


patched = 0
for f in sorted(venv.glob("share/*/cmake/*.cmake")):
    text = f.read_text(encoding="utf-8")
    new = foreign.sub(local, text)
    if new != text:
        f.write_text(new, encoding="utf-8")
        patched += 1
left = [str(f) for f in venv.glob("share/*/cmake/*.cmake") if "/opt/python/" in f.read_text(encoding="utf-8")]
if left:
    sys.exit(f"[interfaces] error: build-machine paths remain in {left[:3]}")
print(f"[interfaces] CMake exports: {patched} file(s) patched to {py_inc} and {np_inc}")
EOF

# colcon and CMake look packages up in the venv prefix; the generators run under the venv's Python.
export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
mkdir -p "$work"
if ! "$venv/bin/colcon" --log-base "$work/log" build --merge-install \
      --base-paths "${pkgs[@]}" --build-base "$work/build" --install-base "$venv" \
      --event-handlers console_cohesion+ desktop_notification- terminal_title- \
      --cmake-args -DPython3_EXECUTABLE="$py" -DPYTHON_EXECUTABLE="$py" -DBUILD_TESTING=OFF \
                   -DCMAKE_BUILD_TYPE=Release >"$log" 2>&1; then
  tail -n 40 "$log" >&2
  die "colcon build of ${pkgs[*]#src/} failed (full logs: $work/log/latest_build)"
fi
for p in "${pkgs[@]}"; do
  [ "$p" = src/third_party/tf2_msgs ] && : >"$venv/$vendored_marker"
done

check_import >"$log" 2>&1 || { cat "$log" >&2; die "the built interfaces do not import from $py"; }
rm -f "$venv"/.lfo-interfaces-stamp-*
touch "$stamp"
echo "[interfaces] built ${pkgs[*]#src/} in $(( $(date +%s) - start )) s"
