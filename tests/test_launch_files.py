"""The launch files, checked statically (``launch`` is not installable here): every launch file is installed,
every node names an existing package and console script, every parameter it sets is declared by that node
(its ``PARAMS``, read now, never copied), and every ``$(var ...)`` is a declared argument."""

from __future__ import annotations

import ast
import glob
import importlib
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("lfo_learner", "lfo_sim")
LAUNCH_FILES = sorted((REPO / "src").glob("*/launch/*.launch.xml"))
#: rclpy declares this one on every node.
RCLPY_PARAMS = {"use_sim_time"}


def _setup_call(pkg: str) -> ast.Call:
    tree = ast.parse((REPO / "src" / pkg / "setup.py").read_text())
    return next(n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "setup")


def console_scripts(pkg: str) -> dict[str, str]:
    """executable -> "module:function" from the package's setup.py."""
    call = _setup_call(pkg)
    eps = next(k.value for k in call.keywords if k.arg == "entry_points")
    scripts = ast.literal_eval(eps)["console_scripts"]
    out = {}
    for line in scripts:
        name, target = (s.strip() for s in line.split("=", 1))
        out[name] = target
    return out


def installed_launch_files(pkg: str) -> set[str]:
    """The launch files setup.py installs into share/<pkg>/launch (its data_files, globs evaluated there)."""
    src = (REPO / "src" / pkg / "setup.py").read_text()
    assert '"share/" + PACKAGE + "/launch"' in src, f"{pkg}/setup.py does not install launch files"
    patterns = re.findall(r'glob\("([^"]+)"\)', src)
    cwd = os.getcwd()
    try:
        os.chdir(REPO / "src" / pkg)
        return {Path(f).name for p in patterns for f in glob.glob(p)}
    finally:
        os.chdir(cwd)


def node_params(target: str) -> set[str]:
    module = importlib.import_module(target.split(":")[0])
    return {p.name for p in module.PARAMS} | RCLPY_PARAMS


def test_there_are_launch_files_for_record_predict_and_control():
    names = {p.name for p in LAUNCH_FILES if p.parent.parent.name == "lfo_learner"}
    assert {"record.launch.xml", "predict.launch.xml", "control.launch.xml"} <= names


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: f"{p.parent.parent.name}/{p.name}")
def test_launch_file_names_only_what_exists(path):
    pkg = path.parent.parent.name
    assert path.name in installed_launch_files(pkg)
    root = ET.parse(path).getroot()
    assert root.tag == "launch"
    args = {a.get("name") for a in root.iter("arg")}
    text = path.read_text()
    for used in re.findall(r"\$\(var ([^)]+)\)", text):
        assert used in args, f"{path.name}: $(var {used}) is not a declared <arg>"
    nodes = list(root.iter("node"))
    assert nodes, path
    for node in nodes:
        node_pkg, exe = node.get("pkg"), node.get("exec")
        assert node_pkg in PACKAGES, f"{path.name}: unknown package {node_pkg!r}"
        scripts = console_scripts(node_pkg)
        assert exe in scripts, f"{path.name}: {node_pkg} has no executable {exe!r} (has {sorted(scripts)})"
        declared = node_params(scripts[exe])
        for param in node.iter("param"):
            name = param.get("name")
            assert name in declared, f"{path.name}: {node_pkg}/{exe} declares no parameter {name!r}"
            assert param.get("value") is not None, f"{path.name}: parameter {name!r} has no value"


def test_every_node_of_a_launch_file_runs_in_its_namespace_argument():
    for path in LAUNCH_FILES:
        root = ET.parse(path).getroot()
        pushes = [p.get("namespace") for p in root.iter("push-ros-namespace")]
        assert pushes == ["$(var namespace)"], path.name
