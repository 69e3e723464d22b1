"""Start lfo nodes as real processes and stop them cleanly (used by ``lfo demo``, benchmarks and tests).

No rclpy here: the caller's process stays out of DDS unless it wants in. Why the care: a node killed with
SIGKILL leaves Fast DDS shared-memory segments in /dev/shm, so :meth:`NodeProcess.stop` asks politely
first (SIGTERM, which every lfo node handles), waits, and only then kills and cleans up with ``fastdds shm
clean``. Each process gets its own session so that a Ctrl-C in the terminal reaches the supervisor only,
which then stops its children in order.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Mapping, Sequence

from lfo_msgs_py.dds import apply_profiles

SHM_DIR = Path("/dev/shm")
_PORT_MUTEX = re.compile(r"sem\.fastrtps_port\d+_mutex")


def find_executable(package: str, executable: str) -> str:
    """Path of a node executable, looked up the way ``ros2 run`` does, then in this venv, then on PATH."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix

        try:
            candidate = Path(get_package_prefix(package)) / "lib" / package / executable
            if candidate.is_file() and os.access(candidate, os.X_OK):
                return str(candidate)
        except (PackageNotFoundError, ValueError, LookupError, OSError):
            pass
    except ImportError:
        pass
    candidate = Path(sys.prefix) / "bin" / executable
    if candidate.is_file() and os.access(candidate, os.X_OK):
        return str(candidate)
    found = shutil.which(executable)
    if found:
        return found
    raise FileNotFoundError(
        f"executable '{executable}' of package '{package}' not found (run scripts/setup.sh, or colcon build and "
        "source the install)"
    )


def ros_env(domain_id: int | None = None, log_dir: str | os.PathLike | None = None,
            extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for child nodes: loopback-only discovery, an own domain and log dir if given."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["PYTHONUNBUFFERED"] = "1"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    if log_dir is not None:
        env["ROS_LOG_DIR"] = str(log_dir)
    if extra:
        env.update(extra)
    apply_profiles(env)  # lfo's Fast DDS timings for every child, lfo node or not (lfo_msgs_py.dds)
    return env


def shm_segments() -> set[str]:
    """Names of Fast DDS shared-memory files currently in /dev/shm."""
    if not SHM_DIR.is_dir():
        return set()
    return {p.name for p in SHM_DIR.iterdir() if "fastrtps" in p.name or "fast_datasharing" in p.name}


def shm_clean() -> None:
    """``fastdds shm clean``, then remove Fast DDS files in /dev/shm that no live process has open or mapped.

    ``fastdds shm clean`` only recognises zombies by their ``_el`` lock files; a participant killed with
    SIGKILL can leave port files without one, which it then ignores. A file no process uses is garbage.
    """
    tool = Path(sys.prefix) / "bin" / "fastdds"
    exe = str(tool) if tool.exists() else shutil.which("fastdds")
    if exe:
        subprocess.run([exe, "shm", "clean"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False,
                       timeout=30)
    in_use = _shm_in_use()
    for name in shm_segments():
        if name not in in_use:
            try:
                (SHM_DIR / name).unlink()
            except OSError:
                pass


def shm_orphans(before: set[str] = frozenset()) -> set[str]:
    """Fast DDS files in /dev/shm, not in ``before``, that no live process uses: what a crashed run leaves.

    The per-port mutexes (``sem.fastrtps_port<N>_mutex``) are left out: Fast DDS opens them by name and never
    unlinks them, on purpose (every later participant on that port reuses them), so a clean run leaves them
    too. Segments and port files of a participant that did not shut down (``fastrtps_*``) are what counts.
    """
    return {n for n in shm_segments() - set(before) - _shm_in_use() if not _PORT_MUTEX.fullmatch(n)}


def _shm_in_use() -> set[str]:
    """Names of /dev/shm files some process has open or mapped (semaphores count through their mapping)."""
    used: set[str] = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            for line in (proc / "maps").read_text().splitlines():
                if "/dev/shm/" in line:
                    used.add(line.rsplit("/dev/shm/", 1)[1].split(" ")[0])
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("/dev/shm/"):
                    used.add(target[len("/dev/shm/"):].split(" ")[0])
        except OSError:
            continue
    return used


class NodeProcess:
    """One node (or any command) in its own process, with its output in a log file."""

    def __init__(self, argv: Sequence[str], *, name: str | None = None, env: Mapping[str, str] | None = None,
                 log_path: str | os.PathLike | None = None, cwd: str | os.PathLike | None = None) -> None:
        self.argv = [str(a) for a in argv]
        self.name = name or Path(self.argv[0]).name
        self.env = dict(env) if env is not None else ros_env()
        self.log_path = Path(log_path) if log_path else None
        self.cwd = cwd
        self.proc: subprocess.Popen | None = None
        self.killed = False

    def start(self) -> NodeProcess:
        log = None
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            log = open(self.log_path, "wb")  # noqa: SIM115 - the child keeps its own descriptor
        try:
            self.proc = subprocess.Popen(
                self.argv, env=self.env, cwd=self.cwd, stdin=subprocess.DEVNULL,
                stdout=log or subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True,
            )
        finally:
            if log is not None:
                log.close()
        return self

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def wait(self, timeout: float | None = None) -> int:
        assert self.proc is not None
        return self.proc.wait(timeout)

    def send(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)

    def stop(self, timeout: float = 15.0, sig: int = signal.SIGTERM) -> int:
        """Stop politely (``sig``), escalate to SIGKILL after ``timeout`` s; returns the exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                # where it is stuck, into its log, before it goes (lfo nodes dump their stacks on SIGUSR1)
                self.proc.send_signal(signal.SIGUSR1)
                try:
                    self.proc.wait(1.0)
                except subprocess.TimeoutExpired:
                    pass
                self.proc.kill()
                self.killed = True
                self.proc.wait(10)
                shm_clean()
        return self.proc.returncode

    def output(self) -> str:
        """Everything the process printed so far (from its log file)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout: float) -> bool:
        """Poll the log until ``text`` appears (or the process exits, or time runs out)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.poll() is not None:
                return text in self.output()
            time.sleep(0.05)
        return False

    def __enter__(self) -> NodeProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def node_command(package: str, executable: str, params: Mapping[str, object] | None = None,
                 extra_args: Sequence[str] = ()) -> list[str]:
    """argv for ``executable`` with ``--ros-args -p name:=value`` for each parameter."""
    argv = [find_executable(package, executable), *extra_args]
    if params:
        argv.append("--ros-args")
        for k, v in params.items():
            if isinstance(v, bool):
                v = "true" if v else "false"
            elif isinstance(v, (list, tuple)):
                v = "[" + ",".join(_param_literal(x) for x in v) + "]"
            argv += ["-p", f"{k}:={v}"]
    return argv


def _param_literal(v: object) -> str:
    return f"'{v}'" if isinstance(v, str) else str(v)


def stop_all(processes: Sequence[NodeProcess], timeout: float = 15.0) -> dict[str, int]:
    """Stop processes in reverse start order; exit codes by name."""
    codes: dict[str, int] = {}
    for p in reversed(list(processes)):
        codes[p.name] = p.stop(timeout)
    return codes


__all__ = [
    "NodeProcess",
    "find_executable",
    "node_command",
    "ros_env",
    "shm_clean",
    "shm_orphans",
    "shm_segments",
    "stop_all",
]

