"""Every package declares what its modules import, in package.xml (ROS packages, rosdep keys) and setup.py.

Why: ``rosdep install`` and ``colcon`` see only package.xml, pip users only setup.py; an import that neither
names works here (the venv happens to have it) and breaks on the next machine. The checker parses every module
of a package with ``ast`` (module-level imports and those inside functions, plus ``__import__`` /
``importlib.import_module`` of a constant name), ignores the standard library (``sys.stdlib_module_names``),
and maps each top-level module through the explicit table below. An import the table does not know fails the
test, so a new dependency cannot be added silently: add it to the table *and* declare it.

Modules of the package itself (``src/<pkg>/<pkg>/``) need an ``exec_depend``; its unit tests
(``src/<pkg>/test/``) an ``exec_depend`` or a ``test_depend``.
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("lfo_msgs_py", "lfo_sim", "lfo_learner")


@dataclass(frozen=True)
class Dep:
    """How one imported top-level module is declared: its package.xml key and its pip distribution.

    ``key=None``: no usable rosdep key (``reason`` says why); the pip distribution must be declared instead.
    ``dist=None``: a ROS package, which setup.py does not name (no distribution metadata on a ROS install).
    """

    key: str | None
    dist: str | None
    reason: str = ""


_ROS_PACKAGES = (
    "rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "std_srvs", "sensor_msgs", "geometry_msgs",
    "nav_msgs", "visualization_msgs", "diagnostic_msgs", "rosgraph_msgs", "ament_index_python", "lfo_interfaces",
    "tf2_msgs",
)
_NO_KEY = "no rosdep key in rosdistro's rosdep/python.yaml (neither a system nor a -pip key)"
#: Imported top-level module -> declaration. rosdep keys as rosdistro's rosdep/python.yaml spells them.
DEPS: dict[str, Dep] = {
    **{name: Dep(name, None) for name in _ROS_PACKAGES},
    "numpy": Dep("python3-numpy", "numpy"),
    "yaml": Dep("python3-yaml", "PyYAML"),
    "sklearn": Dep("python3-sklearn", "scikit-learn"),
    "scipy": Dep("python3-scipy", "scipy"),
    "matplotlib": Dep("python3-matplotlib", "matplotlib"),
    "pytest": Dep("python3-pytest", "pytest"),
    "numba": Dep(None, "numba", "python3-numba resolves only on Debian and Ubuntu bionic/focal, not Jazzy's noble"),
    "mcap": Dep(None, "mcap", _NO_KEY),
    "zstandard": Dep(None, "zstandard", _NO_KEY),
    "lz4": Dep(None, "lz4", _NO_KEY),
    "rosbags": Dep(None, "rosbags", _NO_KEY),
    "rich": Dep(None, "rich", _NO_KEY),
    "hmmlearn": Dep(None, "hmmlearn", _NO_KEY),
    "foxglove": Dep(None, "foxglove-sdk", _NO_KEY),
    "distributed": Dep(None, "distributed", "comes with dask[distributed]; no rosdep key for Jazzy"),
    "dask": Dep(None, "dask", _NO_KEY),
    "llvmlite": Dep(None, "llvmlite", "comes with numba (its JIT); no rosdep key"),
}
#: Keys a package declares for what it ships besides modules (its launch files), not for an import.
LAUNCH_ONLY: dict[str, str] = {"ros2launch": "runs share/<pkg>/launch/*.launch.xml (launch is not installable here)"}
#: Imported only when present (the code catches the ImportError and carries on or explains).
OPTIONAL: dict[str, str] = {
    "torch": "the GRU baseline (extras 'gru'; README: pip install torch)",
    "threadpoolctl": "limits BLAS threads in experiment workers when present (comes with scikit-learn)",
    "websockets": "the Foxglove client of lfo bench viz (explains if missing); tests pin it in requirements-dev.txt",
}
#: Modules only the top-level tests/ import -> the distribution in requirements(-dev).txt that brings them.
TEST_ONLY: dict[str, str] = {"mcap_ros2": "mcap-ros2-support", "catkin_pkg": "colcon-common-extensions"}


# --- the checker -------------------------------------------------------------------------------------------
def imports_of(path: Path) -> list[tuple[str, int]]:
    """(top-level module, line) of every absolute import in a file, wherever it sits in the file."""
    out: list[tuple[str, int]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            called = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else ""
            if called in ("__import__", "import_module") and isinstance(node.args[0].value, str):
                names = [node.args[0].value]
        out += [(n.split(".")[0], node.lineno) for n in names]
    return out


def manifest_deps(package_xml: Path) -> tuple[set[str], set[str]]:
    """(exec dependencies, test dependencies) of a format-3 package.xml (``depend`` counts for both)."""
    root = ET.parse(package_xml).getroot()

    def names(*tags: str) -> set[str]:
        return {(e.text or "").strip() for tag in tags for e in root.iter(tag)}

    return names("exec_depend", "depend", "run_depend"), names("test_depend", "depend")


def _dist_name(requirement: str) -> str:
    return re.split(r"[\s<>=!~;\[]", requirement.strip(), maxsplit=1)[0].lower().replace("_", "-")


def setup_requirements(setup_py: Path) -> tuple[set[str], set[str]]:
    """(install_requires, extras_require["test"]) of a setup.py, normalised distribution names."""
    for node in ast.walk(ast.parse(setup_py.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "setup":
            kw = {k.arg: ast.literal_eval(k.value) for k in node.keywords if k.arg in ("install_requires",
                                                                                       "extras_require")}
            run = {_dist_name(r) for r in kw.get("install_requires", [])}
            test = {_dist_name(r) for r in kw.get("extras_require", {}).get("test", [])}
            return run, test
    raise AssertionError(f"{setup_py}: no setup(...) call")


def check_package(root: Path, siblings: tuple[str, ...] = PACKAGES) -> list[str]:
    """Problems of one package directory ``root`` (holding package.xml, setup.py, <name>/ and test/)."""
    name = root.name
    exec_deps, test_deps = manifest_deps(root / "package.xml")
    run_reqs, test_reqs = setup_requirements(root / "setup.py")
    problems: list[str] = []
    for kind, base in (("run", root / name), ("test", root / "test")):
        files = sorted(base.rglob("*.py")) if base.is_dir() else []
        local = {f.stem for f in files}  # test helpers import each other
        for path in files:
            for mod, line in imports_of(path):
                skip = mod in sys.stdlib_module_names or mod == name or mod in OPTIONAL
                if skip or (kind == "test" and mod in local):
                    continue
                where = f"{name}: {path.relative_to(root)}:{line} imports {mod}"
                if mod in siblings:
                    dep = Dep(mod, mod)
                elif mod in DEPS:
                    dep = DEPS[mod]
                else:
                    problems.append(f"{where}, a third-party module unknown to tests/test_manifests.py: add it to "
                                    "DEPS (with its rosdep key and pip distribution) and declare it")
                    continue
                declared = exec_deps if kind == "run" else exec_deps | test_deps
                if dep.key is not None and dep.key not in declared:
                    tag = "exec_depend" if kind == "run" else "test_depend"
                    problems.append(f"{where}: package.xml lacks <{tag}>{dep.key}</{tag}>")
                reqs = run_reqs if kind == "run" else run_reqs | test_reqs
                if dep.dist is not None and _dist_name(dep.dist) not in reqs:
                    where_req = "install_requires" if kind == "run" else 'install_requires or extras_require["test"]'
                    problems.append(f"{where}: setup.py lacks {dep.dist!r} in {where_req}")
    known_keys = {d.key for d in DEPS.values() if d.key} | set(siblings) | set(LAUNCH_ONLY)
    for key in sorted((exec_deps | test_deps) - known_keys):
        problems.append(f"{name}: package.xml declares {key!r}, a key tests/test_manifests.py does not know")
    return sorted(set(problems))


# --- the packages ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("pkg", PACKAGES)
def test_manifest_and_setup_declare_every_import(pkg):
    assert check_package(REPO / "src" / pkg) == []


@pytest.mark.parametrize("pkg", PACKAGES)
def test_colcon_runs_the_package_tests_with_pytest(pkg):
    """colcon's ament_python test step picks pytest only from a 'test' extra (else setup.py test, long gone)."""
    _run, test = setup_requirements(REPO / "src" / pkg / "setup.py")
    assert "pytest" in test
    assert sorted((REPO / "src" / pkg / "test").glob("test_*.py")), f"{pkg} has no unit tests of its own"
    assert not (REPO / "src" / pkg / "test" / "__init__.py").exists()  # would put src/<pkg> on sys.path


def test_table_names_real_packages_and_distributions():
    """The table itself: ROS names are installed ROS packages, each distribution provides its module."""
    index = Path(sys.prefix) / "share" / "ament_index" / "resource_index" / "packages"
    provided = importlib.metadata.packages_distributions()
    for mod, dep in DEPS.items():
        if dep.dist is None:
            assert (index / dep.key).is_file(), f"{dep.key} is not an installed ROS package"
        else:
            dists = {d.lower() for d in provided.get(mod, [])}
            assert dep.dist.lower() in dists, f"{mod} comes from {dists}, not {dep.dist}"
        assert dep.key is not None or dep.reason, mod
    for mod, dist in TEST_ONLY.items():
        assert provided.get(mod), f"{mod} is not installed (it comes with {dist})"


def _pins(path: Path) -> set[str]:
    lines = [ln.split("#", 1)[0].strip() for ln in path.read_text().splitlines()]
    return {_dist_name(ln) for ln in lines if ln and not ln.startswith("-")}


def test_requirements_pin_every_runtime_dependency_and_tests_need_only_dev_extras():
    runtime, dev = _pins(REPO / "requirements.txt"), _pins(REPO / "requirements-dev.txt")
    ours = {_dist_name(p) for p in PACKAGES}
    for pkg in PACKAGES:
        run, test = setup_requirements(REPO / "src" / pkg / "setup.py")
        assert run - ours <= runtime, (pkg, sorted(run - ours - runtime))
        assert test <= runtime | dev, (pkg, sorted(test - runtime - dev))
    assert "hmmlearn" in runtime  # `lfo bench em` is a runtime command
    assert "mcap-ros2-support" in dev and "mcap-ros2-support" not in runtime  # only the tests decode with it
    local = {p.stem for p in (REPO / "tests").glob("*.py")}
    for path in sorted((REPO / "tests").glob("*.py")):
        for mod, line in imports_of(path):
            if mod in sys.stdlib_module_names or mod in local or mod in PACKAGES or mod in OPTIONAL:
                continue
            if mod in TEST_ONLY:
                dist = TEST_ONLY[mod]
                assert _dist_name(dist) in dev, f"tests/{path.name}:{line}: {dist} is not in requirements-dev.txt"
                continue
            assert mod in DEPS, f"tests/{path.name}:{line} imports {mod}: add it to DEPS or TEST_ONLY"
            if DEPS[mod].dist is not None:
                assert _dist_name(DEPS[mod].dist) in runtime | dev, f"tests/{path.name}:{line}: {mod} is not pinned"


# --- the checker can fail ----------------------------------------------------------------------------------
def _fake_package(tmp_path: Path, module: str, test_module: str = "", exec_deps=("rclpy",), reqs=()) -> Path:
    root = tmp_path / "fake_pkg"
    (root / "fake_pkg").mkdir(parents=True)
    (root / "test").mkdir()
    deps = "".join(f"  <exec_depend>{d}</exec_depend>\n" for d in exec_deps)
    (root / "package.xml").write_text(
        f'<?xml version="1.0"?>\n<package format="3">\n  <name>fake_pkg</name>\n{deps}'
        "  <test_depend>python3-pytest</test_depend>\n</package>\n"
    )
    (root / "setup.py").write_text(
        f"from setuptools import setup\nsetup(name='fake_pkg', install_requires={list(reqs)!r}, "
        "extras_require={'test': ['pytest']})\n"
    )
    (root / "fake_pkg" / "__init__.py").write_text("")
    (root / "fake_pkg" / "mod.py").write_text(module)
    (root / "test" / "test_mod.py").write_text(test_module or "import pytest\n")
    return root


def test_checker_reports_an_undeclared_ros_package_even_inside_a_function(tmp_path):
    module = "import os\nimport rclpy\n\n\ndef make_map():\n    from nav_msgs.msg import OccupancyGrid\n"
    problems = check_package(_fake_package(tmp_path, module), siblings=())
    assert problems == [
        "fake_pkg: fake_pkg/mod.py:6 imports nav_msgs: package.xml lacks <exec_depend>nav_msgs</exec_depend>"
    ]
    assert check_package(_fake_package(tmp_path / "ok", module, exec_deps=("rclpy", "nav_msgs")), siblings=()) == []


def test_checker_reports_unknown_imports_and_undeclared_python_dependencies(tmp_path):
    module = "import importlib\nimport numpy\nimportlib.import_module('left_pad')\n"
    problems = check_package(_fake_package(tmp_path, module), siblings=())
    assert any("fake_pkg/mod.py:3 imports left_pad, a third-party module unknown" in p for p in problems), problems
    assert any("lacks <exec_depend>python3-numpy</exec_depend>" in p for p in problems), problems
    assert any("setup.py lacks 'numpy' in install_requires" in p for p in problems), problems
    assert len(problems) == 3, problems


def test_checker_reports_test_imports_and_unknown_keys(tmp_path):
    test_module = "import pytest\nimport yaml\nimport helper\n"
    root = _fake_package(tmp_path, "import mcap\n", test_module=test_module,
                         exec_deps=("rclpy", "python3-scikit-learn"), reqs=["mcap"])
    (root / "test" / "helper.py").write_text("")  # a test helper: a local module, not a dependency
    problems = check_package(root, siblings=())
    assert problems == sorted([
        "fake_pkg: package.xml declares 'python3-scikit-learn', a key tests/test_manifests.py does not know",
        "fake_pkg: test/test_mod.py:2 imports yaml: package.xml lacks <test_depend>python3-yaml</test_depend>",
        "fake_pkg: test/test_mod.py:2 imports yaml: setup.py lacks 'PyYAML' in install_requires or "
        'extras_require["test"]',
    ])
