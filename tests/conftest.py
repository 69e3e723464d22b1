"""Test isolation for every lfo test run.

Each run gets its own ROS_DOMAIN_ID, loopback-only discovery (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: unset,
Fast DDS multicasts off the host) and a temporary ROS_LOG_DIR, set before anything imports rclpy so child
processes inherit them. At the end the run must not have left Fast DDS shared-memory segments behind.
"""

from __future__ import annotations

import os
import random
import sys
import tempfile
from pathlib import Path

import pytest

_LOG_DIR = tempfile.mkdtemp(prefix="lfo-test-roslog-")
os.environ["ROS_DOMAIN_ID"] = os.environ.get("LFO_TEST_DOMAIN_ID") or str(random.SystemRandom().randint(1, 232))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_LOG_DIR"] = _LOG_DIR
os.environ["AMENT_PREFIX_PATH"] = sys.prefix
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(tempfile.gettempdir()) / "lfo-numba-cache"))

REPO = Path(__file__).resolve().parent.parent
for _pkg in ("lfo_msgs_py", "lfo_sim", "lfo_learner"):
    _src = str(REPO / "src" / _pkg)
    if _src not in sys.path:
        sys.path.insert(0, _src)


@pytest.fixture(scope="session", autouse=True)
def _no_leftover_shm():
    """Fail the run if it leaves Fast DDS shared-memory segments (a participant that did not exit cleanly)."""
    from lfo_learner.processes import shm_clean, shm_segments

    before = shm_segments()
    yield
    import gc

    gc.collect()
    leftover = shm_segments() - before
    if leftover:
        # A deliberately SIGKILLed participant (the recovery test) leaves segments: cleaned here as a user
        # would. Segments of live participants survive a clean: those are the leak this check is for.
        shm_clean()
        still = shm_segments() - before
        assert not still, f"test run left Fast DDS shm segments: {sorted(still)[:10]}"


@pytest.fixture
def ros_tmp(tmp_path):
    """A per-test directory for node logs and outputs."""
    d = tmp_path / "ros"
    d.mkdir()
    return d


@pytest.fixture
def procs():
    """Start node processes that are always stopped at teardown, whatever the test did."""
    from lfo_learner.processes import NodeProcess

    started: list[NodeProcess] = []

    def start(proc: NodeProcess) -> NodeProcess:
        started.append(proc)
        return proc.start()

    yield start
    for p in reversed(started):
        p.stop()
