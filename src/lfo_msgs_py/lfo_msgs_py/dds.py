"""lfo's Fast DDS timing defaults: one profiles file, applied to every lfo process unless you bring your own.

Why: in lock-step one lost message stops the world until DDS repairs it, and Fast DDS's stock timings repair
in seconds. Measured here (``lfo bench viz``, 300-step episodes, 18 rounds each): about one run in six with an
extra participant on the graph spent ~3 s on its first step, because the expert's participant had not yet
learnt of the simulator's when the first scan went out and heard of it only at the next periodic participant
announcement (every 3 s). With announcements every 0.5 s the worst first step was 0.5 s; with the writers'
heartbeat at 0.1 s too (samples a reader missed are re-sent sooner) the benchmark's 18 rounds took 30 s
instead of 48-89 s. The file (``fastdds_profiles.xml`` beside this module) changes only those two timings;
every QoS policy a node sets stays the node's.

When it applies: the RMW is Fast DDS (``RMW_IMPLEMENTATION`` unset or ``rmw_fastrtps_*``), the environment
names no profiles file of its own (``FASTRTPS_DEFAULT_PROFILES_FILE`` / ``FASTDDS_DEFAULT_PROFILES_FILE``), the
working directory has no ``DEFAULT_FASTRTPS_PROFILES.xml`` (Fast DDS loads that one by itself), and
``LFO_DDS_PROFILES`` is not ``0``. It must be set before the process's first DDS participant exists: every
lfo entry point calls :func:`apply_profiles` before ``rclpy.init``, and child processes inherit it.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

#: The profiles file lfo ships.
PROFILES_FILE = Path(__file__).resolve().parent / "fastdds_profiles.xml"
#: The environment variables Fast DDS reads a profiles file from (2.x, and 3.x's new name).
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
#: Set to ``0`` to keep Fast DDS's stock timings.
OPT_OUT_VAR = "LFO_DDS_PROFILES"


def profiles_wanted(environ: MutableMapping[str, str] | None = None, cwd: str | os.PathLike | None = None) -> bool:
    """Whether lfo's profiles file should be used in ``environ`` (see the module docstring)."""
    env = os.environ if environ is None else environ
    rmw = env.get("RMW_IMPLEMENTATION", "")
    if env.get(OPT_OUT_VAR, "1") == "0" or (rmw and not rmw.startswith("rmw_fastrtps")):
        return False
    if any(env.get(v) for v in PROFILE_VARS):
        return False
    return not (Path(cwd if cwd is not None else os.getcwd()) / "DEFAULT_FASTRTPS_PROFILES.xml").exists()


def apply_profiles(environ: MutableMapping[str, str] | None = None, cwd: str | os.PathLike | None = None) -> bool:
    """Point Fast DDS at lfo's profiles file in ``environ`` (default: this process's) where wanted; True if so."""
    env = os.environ if environ is None else environ
    if not profiles_wanted(env, cwd) or not PROFILES_FILE.is_file():
        return False
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(PROFILES_FILE)
    return True


__all__ = ["OPT_OUT_VAR", "PROFILES_FILE", "PROFILE_VARS", "apply_profiles", "profiles_wanted"]
