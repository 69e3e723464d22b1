"""Test isolation for every lfo test run.

Each run gets its own ROS_DOMAIN_ID, loopback-only discovery (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: unset,
Fast DDS multicasts off the host) and a temporary ROS_LOG_DIR, set before anything imports rclpy so child
processes inherit them. At the end the run must not have left Fast DDS shared-memory segments behind.

The lfo packages are imported as installed (scripts/setup.sh, or a colcon install on PYTHONPATH), never from
``src/`` put on ``sys.path``: the tests exercise what users run. Each package's pure unit tests live in its own
``src/<pkg>/test/`` (run by ``colcon test`` too) and need none of this.
"""

from __future__ import annotations

import os
import random
import sys
import tempfile
import time
from pathlib import Path

import pytest

from lfo_msgs_py.dds import apply_profiles

_LOG_DIR = tempfile.mkdtemp(prefix="lfo-test-roslog-")
os.environ["ROS_DOMAIN_ID"] = os.environ.get("LFO_TEST_DOMAIN_ID") or str(random.SystemRandom().randint(1, 232))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_LOG_DIR"] = _LOG_DIR
os.environ["AMENT_PREFIX_PATH"] = sys.prefix
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
apply_profiles()  # the tests' own participants use lfo's Fast DDS timings too (lfo_msgs_py.dds)
os.environ.setdefault("NUMBA_CACHE_DIR", str(Path(tempfile.gettempdir()) / "lfo-numba-cache"))


@pytest.fixture(scope="session", autouse=True)
def _no_leftover_shm():
    """Fail the run if a participant of its own is still alive at the end (a node never shut down).

    What each node test leaves behind in /dev/shm is judged by :func:`_shm_per_test`, before anything is
    cleaned. Here only segments still mapped by this process tree count (an unlinked "(deleted)" mapping is
    not a leftover: its file is gone already); segments of other runs on the machine are not ours to judge.
    """
    from lfo_learner.tools.processes import shm_segments

    before = shm_segments()
    yield
    import gc

    gc.collect()
    ours = {name for name, pids in _shm_users().items() if pids & _our_tree()} - before
    assert not ours, f"test run left Fast DDS shm segments held by its own processes: {sorted(ours)[:10]}"


@pytest.fixture(autouse=True)
def _shm_per_test(request):
    """A node test must not leave Fast DDS shared-memory files that no process uses (orphans).

    Orphans are compared before and after the test, with nothing cleaned in between: a child that exits
    without tearing its participant down shows up here. A test that kills a participant on purpose (SIGKILL)
    cleans its own orphans with ``shm_clean()`` right after, as a user would with ``fastdds shm clean``.
    """
    if request.node.get_closest_marker("ros") is None:
        yield
        return
    from lfo_learner.tools.processes import shm_orphans, shm_segments

    before = shm_segments()
    yield
    left = shm_orphans(before)
    # give files that are on their way out up to 3 s: one CI run under heavy load (three suites' worth of
    # work on 2 cores) reported files of the latency bench's nodes here, and whether they were still being
    # removed is not known. An orphan of a process that died without tearing down stays, and fails as before
    deadline = time.monotonic() + 3.0
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = shm_orphans(before)
    assert not left, f"{request.node.name} left orphaned Fast DDS shm files: {sorted(left)[:10]}"


def _shm_users() -> dict[str, set[int]]:
    users: dict[str, set[int]] = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for line in (proc / "maps").read_text().splitlines():
                if line.endswith("(deleted)"):  # unlinked already: not a leftover
                    continue
                if "/dev/shm/fastrtps" in line or "/dev/shm/sem.fastrtps" in line:
                    users.setdefault(line.rsplit("/dev/shm/", 1)[1].split(" ")[0], set()).add(int(proc.name))
        except OSError:
            continue
    return users


def _our_tree() -> set[int]:
    """This process and its descendants."""
    parent: dict[int, int] = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                parent[int(proc.name)] = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    tree = {os.getpid()}
    changed = True
    while changed:
        changed = False
        for pid, ppid in parent.items():
            if ppid in tree and pid not in tree:
                tree.add(pid)
                changed = True
    return tree


@pytest.fixture
def ros_tmp(tmp_path):
    """A per-test directory for node logs and outputs."""
    d = tmp_path / "ros"
    d.mkdir()
    return d


@pytest.fixture
def procs():
    """Start node processes that are always stopped at teardown, whatever the test did."""
    from lfo_learner.tools.processes import NodeProcess

    started: list[NodeProcess] = []

    def start(proc: NodeProcess) -> NodeProcess:
        started.append(proc)
        return proc.start()

    yield start
    for p in reversed(started):
        p.stop()


@pytest.fixture
def start(ros_tmp, procs):
    """start(name, pkg, exe, params, extra=(), ns=None): a node process (log in ``ros_tmp``), stopped at teardown.

    ``extra``: arguments before ``--ros-args`` (a player's bag); ``ns``: the node's namespace (``-r __ns:=``).
    """
    from lfo_learner.tools.processes import NodeProcess, node_command, ros_env

    def _start(name, pkg, exe, params, extra=(), ns=None):
        argv = node_command(pkg, exe, params, extra_args=extra)
        if ns:
            argv += ["-r", f"__ns:={ns}"] if "--ros-args" in argv else ["--ros-args", "-r", f"__ns:={ns}"]
        return procs(NodeProcess(argv, name=name, env=ros_env(), log_path=ros_tmp / f"{name}.log"))

    return _start

