"""The ``lfo bag`` commands: ``info`` (text and JSON, several files, a truncated one) and ``recover``."""

from __future__ import annotations

import argparse
import json

from bagutil import make_vacuum_traces

from lfo_learner.data.dataset import write_bag


def _run(argv: list[str]) -> int:
    from lfo_learner.commands import bag

    parser = argparse.ArgumentParser(prog="lfo")
    bag.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_bag_info_and_recover_commands(tmp_path, capsys):
    path = tmp_path / "demo.mcap"
    write_bag(path, make_vacuum_traces(2, 10))
    assert _run(["bag", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "Topic: /lfo/scan | Type: sensor_msgs/msg/LaserScan | Count: 20 | Serialization Format: cdr" in out
    assert "ep1  map=map1  expert=zz  seed=1  steps=10" in out and "ROS Distro:        jazzy" in out
    assert _run(["bag", "info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["message_count"] == 2 + 4 * 20 and [e["id"] for e in info["episodes"]] == ["ep0", "ep1"]

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert _run(["bag", "info", str(path), str(cut)]) == 2
    captured = capsys.readouterr()
    assert "Files:             demo.mcap" in captured.out
    assert f"lfo bag recover {cut}" in captured.err and "truncated" in captured.err
    assert _run(["bag", "recover", str(cut)]) == 0
    assert "Messages:" in capsys.readouterr().out
    recovered = tmp_path / "cut.recovered.mcap"
    assert _run(["bag", "info", str(recovered)]) == 0
    assert _run(["bag", "recover", str(cut)]) == 2  # exists: refuses to overwrite without -f
    assert "exists" in capsys.readouterr().err
    assert _run(["bag", "recover", str(cut), "-o", str(tmp_path / "x.mcap"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["output"] == str(tmp_path / "x.mcap")
