"""Every command and node against a corpus of bad inputs: one clear line, a meaningful exit code, no traceback,
no hang (each run is bounded).

The corpus is generated here from a committed bag and a trained model: truncations, bit flips inside and
outside chunks, a garbage file, a directory, a missing path, an over-long name, wrong encodings, damaged and
poisoned model files, bad feature specs and bad node parameters. Exit code 2 means bad input; a damaged bag
that ``lfo bag recover`` can repair is refused with that suggestion by the commands that read it.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lfo_learner.bag.reader import McapFile
from lfo_learner.tools.processes import ros_env

REPO = Path(__file__).resolve().parent.parent
GOOD = REPO / "bags" / "seq-8x8-0.mcap"
BIN = Path(sys.prefix) / "bin"
TIMEOUT = 120


def _run(argv: list[str]) -> subprocess.CompletedProcess:
    """A node (or any executable) in its own process, bounded in time."""
    return subprocess.run(argv, capture_output=True, text=True, timeout=TIMEOUT, env=ros_env(),
                          stdin=subprocess.DEVNULL)


def _lfo(capsys, *args: str) -> subprocess.CompletedProcess:
    """The ``lfo`` command in this process (fast: no interpreter start per case). An exception escaping
    ``main`` is what a user would see as a traceback, so it fails the test as one."""
    from lfo_learner.cli import main

    capsys.readouterr()
    try:
        code = main(list(args))
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return subprocess.CompletedProcess(["lfo", *args], code, out.out, out.err)


def _one_clear_line(proc: subprocess.CompletedProcess, prog: str) -> str:
    """The error line; fails on a traceback, on no message, or on a message spread over several lines."""
    err = proc.stderr
    assert "Traceback" not in err and "Traceback" not in proc.stdout, err[-2000:]
    mine = [ln for ln in err.splitlines() if ln.startswith(f"{prog}:") or ln.startswith(f"{prog} ")]
    assert len(mine) == 1, err[-2000:]
    others = [ln for ln in err.splitlines() if ln.strip() and ln not in mine and not ln.startswith("[")]
    assert not others, f"more than one line of message: {err[-2000:]}"  # rcl's own "[ERROR] ..." lines aside
    return mine[0]


# --- the corpus ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fuzz")
    data = GOOD.read_bytes()
    f = McapFile(GOOD)
    chunks = list(f.iter_chunks())
    f.close()
    out: dict[str, Path] = {}

    def put(name: str, b: bytes) -> None:
        out[name] = d / f"{name}.mcap"
        out[name].write_bytes(b)

    put("empty", b"")
    put("magic_only", data[:8])
    for frac in (0.1, 0.5, 0.97):
        put(f"truncated_{int(frac * 100)}", data[: int(len(data) * frac)])
    flipped = bytearray(data)
    c = chunks[len(chunks) // 2]
    flipped[c.data_offset + c.data_length // 2] ^= 0x20
    put("flip_in_chunk", bytes(flipped))
    flipped = bytearray(data)
    flipped[c.offset + 1] ^= 0x40  # inside the chunk record's length field
    put("flip_chunk_length", bytes(flipped))
    flipped = bytearray(data)
    flipped[len(data) - 200] ^= 0x01  # the summary section
    put("flip_in_summary", bytes(flipped))
    flipped = bytearray(data)
    flipped[2] ^= 0xFF
    put("bad_magic", bytes(flipped))
    put("garbage", np.random.default_rng(0).bytes(50_000))
    out["directory"] = d / "adir"
    out["directory"].mkdir()
    out["missing"] = d / "no_such.mcap"
    out["long_name"] = d / ("x" * 300 + ".mcap")
    out["json_encoded"] = _json_channel_bag(d / "json_encoded.mcap")
    return out


def _json_channel_bag(path: Path) -> Path:
    """A bag whose /lfo/scan channel is JSON with a jsonschema schema: not ROS 2 CDR."""
    from mcap.writer import Writer

    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema("sensor_msgs/msg/LaserScan", "jsonschema", b"{}")
        cid = w.register_channel("/lfo/scan", "json", sid)
        aid = w.register_channel("/lfo/cmd_vel", "json", w.register_schema("geometry_msgs/msg/TwistStamped",
                                                                           "jsonschema", b"{}"))
        for i in range(3):
            w.add_message(cid, log_time=i + 1, publish_time=i + 1, data=b"{}")
            w.add_message(aid, log_time=i + 1, publish_time=i + 1, data=b"{}")
        w.finish()
    return path


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    from lfo_learner.learning.training import train_from_bags

    out = tmp_path_factory.mktemp("fuzzmodel") / "m.npz"
    train_from_bags([GOOD], out, kind="lfodbn", config={"n_states": 4, "n_iter": 3, "n_restarts": 1})
    return out


@pytest.fixture(scope="module")
def bad_models(model, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("badmodels")
    raw = model.read_bytes()
    out = {}
    out["truncated"] = d / "truncated.npz"
    out["truncated"].write_bytes(raw[: len(raw) // 2])
    out["not_zip"] = d / "not_zip.npz"
    out["not_zip"].write_bytes(b"this is not a model")
    with np.load(model) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(arrays["__meta__"].tobytes())
    for name, key, value in (("nan_emit", "emit_table", np.nan), ("negative_trans", "trans_table", -0.5)):
        bad = dict(arrays)
        table = np.array(bad[key], dtype=float)
        table.flat[0] = value
        bad[key] = table
        out[name] = d / f"{name}.npz"
        np.savez(out[name], **bad)
    pickled = dict(arrays)
    pickled["evil"] = np.array([{"a": 1}], dtype=object)
    out["pickled"] = d / "pickled.npz"
    buf = io.BytesIO()
    np.savez(buf, **pickled)
    out["pickled"].write_bytes(buf.getvalue())
    newer = dict(arrays)
    newer["__meta__"] = np.frombuffer(json.dumps({**meta, "format_version": 99}).encode(), dtype=np.uint8)
    out["wrong_version"] = d / "wrong_version.npz"
    np.savez(out["wrong_version"], **newer)
    return out


# --- commands on damaged bags ----------------------------------------------------------------------------
DAMAGED = ["empty", "magic_only", "truncated_10", "truncated_50", "truncated_97", "flip_in_chunk",
           "flip_chunk_length", "flip_in_summary", "bad_magic", "garbage", "directory", "missing", "long_name",
           "json_encoded"]


@pytest.mark.parametrize("case", DAMAGED)
def test_lfo_eval_refuses_a_bad_bag_in_one_line(case, corpus, model, capsys):
    proc = _lfo(capsys, "eval", str(model), str(corpus[case]))
    if case == "flip_in_summary" and proc.returncode == 0:
        return  # the data section is intact: reading without the summary is right
    assert proc.returncode == 2, proc.stderr
    _one_clear_line(proc, "lfo eval")


@pytest.mark.parametrize("case", DAMAGED)
def test_lfo_bag_info_and_recover_answer_in_one_line(case, corpus, tmp_path, capsys):
    info = _lfo(capsys, "bag", "info", str(corpus[case]))
    if info.returncode != 0:
        assert info.returncode == 2, info.stderr
        _one_clear_line(info, "lfo bag")
    rec = _lfo(capsys, "bag", "recover", str(corpus[case]), "-o", str(tmp_path / "out.mcap"), "--json")
    if rec.returncode == 0:
        report = json.loads(rec.stdout)
        assert {"kept_messages", "dropped_messages", "dropped_chunks"} <= set(report)
    else:
        assert rec.returncode == 2, rec.stderr
        _one_clear_line(rec, "lfo bag")


@pytest.mark.parametrize("case", ["truncated_50", "flip_in_chunk", "garbage", "json_encoded"])
def test_lfo_train_refuses_a_bad_bag_in_one_line(case, corpus, tmp_path, capsys):
    proc = _lfo(capsys, "train", str(corpus[case]), "-o", str(tmp_path / "m.npz"))
    assert proc.returncode == 2, proc.stderr
    _one_clear_line(proc, "lfo train")
    assert not (tmp_path / "m.npz").exists()


# --- bad models and specs --------------------------------------------------------------------------------
@pytest.mark.parametrize("case", ["truncated", "not_zip", "nan_emit", "negative_trans", "pickled", "wrong_version"])
def test_a_bad_model_file_is_refused_in_one_line(case, bad_models, capsys):
    proc = _lfo(capsys, "eval", str(bad_models[case]), str(GOOD))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    _one_clear_line(proc, "lfo eval")


@pytest.mark.ros
@pytest.mark.parametrize("case", ["truncated", "nan_emit"])
def test_the_learner_node_refuses_a_bad_model_file_in_one_line(case, bad_models):
    node = _run([str(BIN / "learner"), "--ros-args", "-p", f"model_path:={bad_models[case]}"])
    assert node.returncode == 2, node.stderr
    _one_clear_line(node, "learner")


@pytest.mark.parametrize("text", [
    "version: 99\nname: x\n",
    "version: 1\nperception: {topic: /lfo/scan, type: sensor_msgs/msg/LaserScan, stamp: header.stamp}\n",
    "this: [is: not yaml\n",
    "version: 1\nname: x\nperception: {topic: /lfo/scan, type: sensor_msgs/msg/LaserScan, stamp: header.stamp}\n"
    "features: [{name: a, field: no_such_field, threshold: {op: '>=', value: 1}}]\n"
    "action: {topic: /lfo/cmd_vel, type: geometry_msgs/msg/TwistStamped, stamp: header.stamp, rule: nope}\n",
])
def test_a_bad_feature_spec_is_refused_in_one_line(text, tmp_path, capsys):
    spec = tmp_path / "spec.yaml"
    spec.write_text(text)
    proc = _lfo(capsys, "train", "--feature-spec", str(spec), str(GOOD), "-o", str(tmp_path / "m.npz"))
    assert proc.returncode == 2, proc.stderr
    _one_clear_line(proc, "lfo train")


# --- bad node parameters ---------------------------------------------------------------------------------
@pytest.mark.ros
@pytest.mark.parametrize("exe, params", [
    ("simulator", ["map:=no_such_map"]),
    ("simulator", ["steps:=-3"]),
    ("simulator", ["world:=moon"]),
    ("expert", ["expert:=nobody"]),
    ("recorder", ["name_pattern:='{nosuch}.mcap'"]),
    ("recorder", ["log_time:=yesterday"]),
    ("learner", ["model_path:="]),
    ("learner", ["model_path:=/no/such/model.npz"]),
    ("player", ["bags:=['/no/such.mcap']"]),
])
def test_bad_node_parameters_exit_2_in_one_line(exe, params):
    argv = [str(BIN / exe), "--ros-args"]
    for p in params:
        argv += ["-p", p]
    proc = _run(argv)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    _one_clear_line(proc, exe)
