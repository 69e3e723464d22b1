"""The workspace builds as ROS packages: valid manifests, colcon build, executables found as ``ros2 run`` does.

An invalid package.xml is silently built as a plain Python package by colcon (it only warns "Failed to
parse ROS package manifest"), so these tests fail on that warning and check the manifests themselves.
"""

from __future__ import annotations

import configparser
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lfo_msgs_py.contract import TOPICS

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("lfo_msgs_py", "lfo_sim", "lfo_learner")
EXECUTABLES = {
    "lfo_sim": ("simulator", "expert"),
    "lfo_learner": ("recorder", "player", "learner", "lfo"),
}
#: Dependencies the import scan of tests/test_manifests.py cannot see (looked up at run time) or that are easy
#: to forget; the scan checks the rest.
EXTRA_EXEC_DEPENDS = {
    "lfo_msgs_py": {"rcl_interfaces", "builtin_interfaces"},
    "lfo_sim": {"nav_msgs", "visualization_msgs", "python3-numpy"},
    "lfo_learner": {"lfo_sim", "std_srvs", "ament_index_python", "python3-numpy", "python3-yaml", "python3-sklearn"},
}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_manifest_is_valid_format3_ament_python(pkg):
    from catkin_pkg.package import parse_package

    package = parse_package(str(REPO / "src" / pkg / "package.xml"))  # raises InvalidPackage on errors
    package.validate()
    assert package.name == pkg
    assert package.package_format == 3
    assert package.get_build_type() == "ament_python"
    deps = {d.name for d in package.exec_depends}
    assert "rclpy" in deps
    if pkg != "lfo_msgs_py":
        assert "lfo_msgs_py" in deps
    assert {d.name for d in package.test_depends} >= {"python3-pytest"}  # colcon test runs src/<pkg>/test/
    assert deps >= EXTRA_EXEC_DEPENDS[pkg]
    if pkg in ("lfo_msgs_py", "lfo_learner"):  # defines the contract / records and replays all of it
        assert deps >= {t.type.split("/")[0] for t in TOPICS.values()}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_every_ros_exec_depend_is_an_installed_ros_package(pkg):
    """What rosdep would resolve to a ROS package is found here the way ``ros2 run`` finds packages."""
    from catkin_pkg.package import parse_package

    index = Path(sys.prefix) / "share" / "ament_index" / "resource_index" / "packages"
    # ros2launch runs the launch files; launch is not installable from PyPI (tests/test_launch_files.py checks
    # the files statically instead)
    ros_deps = {d.name for d in parse_package(str(REPO / "src" / pkg / "package.xml")).exec_depends
                if not d.name.startswith("python3-") and d.name != "ros2launch"}
    missing = sorted(d for d in ros_deps if not (index / d).is_file())
    assert not missing, f"{pkg} depends on ROS packages not installed in {sys.prefix}: {missing}"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_setup_cfg_and_resource_marker(pkg):
    root = REPO / "src" / pkg
    cfg = configparser.ConfigParser()
    cfg.read(root / "setup.cfg")
    assert cfg.get("develop", "script_dir") == f"$base/lib/{pkg}"
    assert cfg.get("install", "install_scripts") == f"$base/lib/{pkg}"
    marker = root / "resource" / pkg
    assert marker.is_file() and marker.stat().st_size == 0
    assert (REPO / "colcon.meta").is_file()


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    """``colcon build`` of the workspace into a temporary directory (isolated install)."""
    base = tmp_path_factory.mktemp("colcon")
    colcon = Path(sys.prefix) / "bin" / "colcon"
    proc = subprocess.run(
        [str(colcon), "--log-base", str(base / "log"), "build", "--base-paths", str(REPO / "src"),
         "--build-base", str(base / "build"), "--install-base", str(base / "install"),
         # the rosidl package builds in scripts/setup.sh already, and tests/test_interfaces.py checks it
         "--packages-skip", "lfo_interfaces", "--event-handlers", "console_direct+"],
        cwd=base, capture_output=True, text=True, timeout=300,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "Failed to parse ROS package manifest" not in out, out
    listing = subprocess.run([str(colcon), "list", "--base-paths", str(REPO / "src")], capture_output=True,
                             text=True, timeout=60).stdout
    for pkg in PACKAGES:
        assert f"{pkg}\t" in listing and "(ros.ament_python)" in listing.split(pkg, 1)[1].splitlines()[0], listing
    return base / "install"


def _install_env(install: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(install / p) for p in PACKAGES] + [sys.prefix])
    site = f"lib/python{sys.version_info.major}.{sys.version_info.minor}/site-packages"
    env["PYTHONPATH"] = os.pathsep.join(str(install / p / site) for p in PACKAGES)
    return env


def test_colcon_build_finds_executables_like_ros2_run(colcon_install):
    env = _install_env(colcon_install)
    code = (
        "import os, sys\n"
        "from ament_index_python.packages import get_package_prefix\n"
        f"for pkg, exes in {EXECUTABLES!r}.items():\n"
        "    prefix = get_package_prefix(pkg)\n"
        "    for exe in exes:\n"
        "        path = os.path.join(prefix, 'lib', pkg, exe)\n"
        "        assert os.path.isfile(path) and os.access(path, os.X_OK), path\n"
        "        print(path)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    paths = proc.stdout.split()
    assert all(str(colcon_install) in p for p in paths), paths
    assert len(paths) == sum(len(v) for v in EXECUTABLES.values())


def test_colcon_built_node_starts_with_ros_args(colcon_install):
    """Start the colcon-installed simulator with ``--ros-args -p``: a bad map is refused with exit code 2."""
    env = _install_env(colcon_install)
    exe = colcon_install / "lfo_sim" / "lib" / "lfo_sim" / "simulator"
    proc = subprocess.run([str(exe), "--ros-args", "-p", "map:=no-such-map", "-p", "steps:=5"], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "no-such-map" in proc.stderr and "8x8" in proc.stderr  # names the valid maps
    help_out = subprocess.run([str(exe), "--help"], env=env, capture_output=True, text=True, timeout=60)
    assert help_out.returncode == 0 and "step_period" in help_out.stdout


def test_colcon_test_runs_the_package_test_dir(colcon_install):
    """``colcon test`` of a package finds its ``test/`` dir and runs it with pytest (its dependencies from the
    colcon install): real tests, all passing. colcon exits 0 on failing tests, so the JUnit file decides."""
    import xml.etree.ElementTree as ET

    base = colcon_install.parent
    colcon = Path(sys.prefix) / "bin" / "colcon"
    proc = subprocess.run(
        [str(colcon), "--log-base", str(base / "log"), "test", "--base-paths", str(REPO / "src"),
         "--build-base", str(base / "build"), "--install-base", str(colcon_install),
         "--packages-select", "lfo_sim", "--event-handlers", "console_direct+"],
        cwd=base, capture_output=True, text=True, timeout=300,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    suite = ET.parse(base / "build" / "lfo_sim" / "pytest.xml").getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    assert int(suite.get("tests")) >= 50, out  # the world, map and expert unit tests, not a placeholder
    assert (int(suite.get("failures")), int(suite.get("errors"))) == (0, 0), out
