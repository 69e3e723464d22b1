"""Feature specs: the default reproduces the paper and agrees with the codecs; specs are checked against
the message types; the field reader (decode only what the spec needs) matches full deserialisation; and a
spec file alone lets the learner read another robot's bag with its own message types."""

from __future__ import annotations

import json
import math
import zlib

import numpy as np
import pytest
import yaml
from bagutil import TS, random_message, serialize
from rosbags.typesys.base import Nodetype

from lfo_learner.bag.msgdefs import compile_field_reader, typestore_for
from lfo_learner.bag.writer import BagWriter
from lfo_learner.data.dataset import load_traces
from lfo_learner.data.errors import FeatureSpecError, UnknownFeatureError
from lfo_learner.data.spec import SPEC_DIR, FeatureSpec, FieldPath, default_spec, planar_actions
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

NS = 1_000_000_000
T = TS.types


def _scan(ranges, intens, stamp_ns=5 * NS):
    hdr = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // NS, nanosec=stamp_ns % NS), frame_id="base_link"
    )
    return T["sensor_msgs/msg/LaserScan"](
        header=hdr,
        angle_min=0.0,
        angle_max=3 * math.pi / 2,
        angle_increment=math.pi / 2,
        time_increment=0.0,
        scan_time=0.0,
        range_min=1.0,
        range_max=10.0,
        ranges=np.asarray(ranges, dtype=np.float32),
        intensities=np.asarray(intens, dtype=np.float32),
    )


def _twist(vx, vy, stamp_ns=5 * NS):
    hdr = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns // NS, nanosec=stamp_ns % NS), frame_id="base_link"
    )
    v = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/TwistStamped"](
        header=hdr, twist=T["geometry_msgs/msg/Twist"](linear=v(x=vx, y=vy, z=0.0), angular=v(x=0.0, y=0.0, z=0.0))
    )


def test_default_spec_is_the_papers_and_agrees_with_codecs():
    spec = default_spec()
    assert spec.feature_names == C.FEATURE_NAMES and spec.x_cards == (2,) * 8
    assert spec.action_names == C.ACTIONS and spec.perception_topic == C.TOPIC_SCAN
    assert spec.action.topic == C.TOPIC_CMD_VEL and spec.expert_state_topic == C.TOPIC_EXPERT_STATE
    rng = np.random.default_rng(0)
    edge = np.array([0.0, 0.49999, 0.5, 0.50001, 1.0, 1.4999, 1.5, 1.50001, 2.0, 7.0], dtype=np.float32)
    store = typestore_for({})
    read = spec.perception_reader(store)
    rows, expected = [], []
    for _ in range(300):
        ranges = rng.choice(edge, 4)
        intens = rng.choice(edge, 4)
        msg = _scan(ranges, intens)
        want = codecs.scan_features([float(r) for r in ranges], [float(i) for i in intens])
        assert spec.features_from_msg(msg) == want
        stamp, raw = read(serialize(msg, "sensor_msgs/msg/LaserScan"))
        assert stamp == 5 * NS
        rows.append(raw)
        expected.append(want)
    assert spec.features_from_raw(rows).tolist() == [list(e) for e in expected]


def test_planar_twist_rule_agrees_with_action_from_velocity():
    spec = default_spec()
    vals = [-2.0, -1.0, -0.5, -0.49, 0.0, 0.3, 0.49, 0.5, 0.7, 1.0, 3.0]
    vx, vy = np.meshgrid(vals, vals)
    want = [codecs.action_from_velocity(a, b) for a, b in zip(vx.ravel(), vy.ravel())]
    assert planar_actions(vx.ravel(), vy.ravel()).tolist() == want
    read = spec.action_reader(typestore_for({}))
    for a, b, w in zip(vx.ravel(), vy.ravel(), want):
        msg = _twist(float(a), float(b))
        assert spec.action_from_msg(msg) == w
        stamp, raw = read(serialize(msg, "geometry_msgs/msg/TwistStamped"))
        assert stamp == 5 * NS and spec.actions_from_raw([raw]).tolist() == [w]
    for action in range(5):  # the codec's encoding decodes back
        dx, dy = C.ACTION_DELTAS[action]
        assert spec.action_from_msg(_twist(float(dx), float(dy))) == action


def test_spec_round_trips_and_json_works(tmp_path):
    spec = FeatureSpec.load("default")
    d = spec.to_dict()
    again = FeatureSpec.from_dict(d)
    assert again.to_dict() == d and again.features == spec.features
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(d))
    assert FeatureSpec.load(p).to_dict() == d
    assert FeatureSpec.load(SPEC_DIR / "default.yaml").to_dict() == d
    # reordered action names: the planar rule maps into the spec's order
    d2 = json.loads(json.dumps(d))
    d2["action"]["names"] = ["stand", "up", "down", "left", "right"]
    s2 = FeatureSpec.from_dict(d2)
    assert s2.action_from_msg(_twist(0.0, 0.0)) == 0 and s2.action_from_msg(_twist(0.0, 1.0)) == 1


@pytest.mark.parametrize(
    ("field", "match"),
    [
        ("intensitie[0]", "has no field 'intensitie'"),
        ("header.stampp", "has no field 'stampp'"),
        ("header.frame_id", "is not a number"),
        ("angle_min[0]", "not an array"),
        ("header.stamp.sec.x", "has no fields"),
    ],
)
def test_unknown_field_names_the_field(field, match):
    d = default_spec().to_dict()
    d["features"][0]["field"] = field
    spec = FeatureSpec.from_dict(d)
    with pytest.raises(UnknownFeatureError, match=match) as err:
        spec.validate()
    assert "right_dirt" in str(err.value)


@pytest.mark.parametrize(
    ("patch", "match"),
    [
        (lambda d: d.pop("perception"), "missing or bad key"),
        (lambda d: d["features"][0].update(bins=[1.0]), "exactly one rule"),
        (lambda d: d["features"][0]["threshold"].update(op="=>"), "unknown op"),
        (lambda d: d["features"][0].update(field="a..b"), "bad field path"),
        (lambda d: d["action"].update(rule="telepathy"), "unknown action rule"),
        (lambda d: d["action"].update(names=["a", "b"]), "planar_twist produces"),
        (lambda d: d.update(features=[]), "no features"),
        (lambda d: d.update(pairing={"by": "arrival"}), "pairing"),
    ],
)
def test_malformed_specs_are_typed_errors(patch, match):
    d = default_spec().to_dict()
    patch(d)
    with pytest.raises(FeatureSpecError, match=match):
        FeatureSpec.from_dict(d)


def test_load_unknown_spec_lists_builtins():
    with pytest.raises(FeatureSpecError, match="built-in specs: default"):
        FeatureSpec.load("no-such-spec")


def test_field_path_parsing():
    assert FieldPath.parse("twist.linear.x").steps == ("twist", "linear", "x")
    assert FieldPath.parse("ranges[-1]").steps == ("ranges", -1)
    assert FieldPath.parse("a[0].b[2]").steps == ("a", 0, "b", 2)
    for bad in ("", ".a", "a.", "a[x]", "[0]", "a b"):
        with pytest.raises(FeatureSpecError):
            FieldPath.parse(bad)


def _leaf_paths(type_name: str, msg, prefix=()):
    """Every path to a primitive or string leaf of this message instance (with indices into sequences)."""
    out = []
    for name, desc in TS.fielddefs[type_name][1]:
        value = getattr(msg, name)
        kind = desc[0]
        if kind == Nodetype.BASE:
            out.append((*prefix, name))
        elif kind == Nodetype.NAME:
            if desc[1] == "builtin_interfaces/msg/Time":
                out.append((*prefix, name))
            out.extend(_leaf_paths(desc[1], value, (*prefix, name)))
        else:
            sub = desc[1][0]
            if sub[0] == Nodetype.BASE and sub[1][0] != "string" and len(value):
                out += [(*prefix, name, 0), (*prefix, name, -1), (*prefix, name, len(value) - 1)]
    return out


def _get(msg, path):
    v = msg
    for st in path:
        v = getattr(v, st) if isinstance(st, str) else v[st]
    if hasattr(v, "sec") and hasattr(v, "nanosec"):
        return int(v.sec) * NS + int(v.nanosec)
    return v.item() if isinstance(v, np.generic) else v


@pytest.mark.parametrize(
    "type_name",
    sorted({t.type for t in C.TOPICS.values()})
    + ["sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry", "sensor_msgs/msg/JointState", "visualization_msgs/msg/Marker"],
)
def test_field_reader_matches_full_deserialisation(type_name):
    rng = np.random.default_rng(zlib.crc32(type_name.encode()))  # the same messages every run
    for _ in range(25):
        msg = random_message(type_name, rng)
        paths = _leaf_paths(type_name, msg)
        if not paths:
            continue
        pick = [paths[i] for i in rng.choice(len(paths), min(6, len(paths)), replace=False)]
        reader = compile_field_reader(TS, type_name, pick)
        assert reader is not None
        for little in (True, False):
            data = bytes(TS.serialize_cdr(msg, type_name, little_endian=little))
            got = reader(data)
            want = tuple(_get(msg, p) for p in pick)
            assert len(got) == len(want)
            for g, w, p in zip(got, want, pick):
                if isinstance(w, float) and math.isnan(w):
                    assert math.isnan(g), p
                else:
                    assert g == w, (p, g, w)


def test_field_reader_falls_back_when_it_cannot_help():
    assert compile_field_reader(TS, "visualization_msgs/msg/MarkerArray", [("markers", 0, "id")]) is None
    assert compile_field_reader(TS, "sensor_msgs/msg/LaserScan", [("ranges",)]) is None
    reader = compile_field_reader(TS, "sensor_msgs/msg/LaserScan", [("ranges", 5)])
    with pytest.raises(IndexError):
        reader(serialize(_scan([1, 2, 3, 4], [0, 0, 0, 0]), "sensor_msgs/msg/LaserScan"))


# --- another robot, no code: its own message types, bins, values, a discrete action ----------------------
SONAR_MSG = "std_msgs/Header header\nfloat32[6] ranges\nuint8 mode\n"
COMMAND_MSG = "builtin_interfaces/Time stamp\nint8 command\n"
ROBOT_SPEC = """
name: sonar-bot
perception:
  topic: /bot/sonar
  type: bot_msgs/msg/Sonar
features:
  - {name: front, field: "ranges[0]", bins: [0.5, 2.0]}
  - {name: back, field: "ranges[-1]", threshold: {op: "<", value: 1.0}}
  - {name: mode, field: mode, values: [0, 3, 7]}
action:
  topic: /bot/command
  type: bot_msgs/msg/Command
  stamp: stamp
  rule: discrete
  field: command
  names: [forward, turn, stop]
  mapping: {1: forward, 2: turn, -1: stop}
"""


def _full_text(root: str, deps: dict[str, str]) -> str:
    sep = "=" * 80
    return root + "".join(f"\n{sep}\nMSG: {k}\n{v}" for k, v in deps.items())


def test_another_robots_bag_with_only_a_spec_file(tmp_path):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    time_msg = "int32 sec\nuint32 nanosec\n"
    header_msg = "builtin_interfaces/Time stamp\nstring frame_id\n"
    sonar_def = _full_text(SONAR_MSG, {"std_msgs/Header": header_msg, "builtin_interfaces/Time": time_msg})
    cmd_def = _full_text(COMMAND_MSG, {"builtin_interfaces/Time": time_msg})
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(
        get_types_from_msg(sonar_def, "bot_msgs/msg/Sonar") | get_types_from_msg(cmd_def, "bot_msgs/msg/Command")
    )
    rng = np.random.default_rng(5)
    bag = tmp_path / "bot.mcap"
    want_x, want_y = [], []
    with BagWriter(bag) as w:
        w.add_topic(
            "/bot/sonar",
            "bot_msgs/msg/Sonar",
            definition=("ros2msg", sonar_def),
            digest=store.hash_rihs01("bot_msgs/msg/Sonar"),
        )
        w.add_topic(
            "/bot/command",
            "bot_msgs/msg/Command",
            definition=("ros2msg", cmd_def),
            digest=store.hash_rihs01("bot_msgs/msg/Command"),
        )
        for t in range(40):
            stamp = store.types["builtin_interfaces/msg/Time"](sec=100 + t, nanosec=0)
            ranges = rng.uniform(0, 3, 6).astype(np.float32)
            mode = int(rng.choice([0, 3, 7]))
            sonar = store.types["bot_msgs/msg/Sonar"](
                header=store.types["std_msgs/msg/Header"](stamp=stamp, frame_id="bot"), ranges=ranges, mode=mode
            )
            cmd_raw = int(rng.choice([1, 2, -1]))
            cmd = store.types["bot_msgs/msg/Command"](stamp=stamp, command=cmd_raw)
            log = (100 + t) * NS
            w.write("/bot/sonar", bytes(store.serialize_cdr(sonar, "bot_msgs/msg/Sonar")), log + 1)
            w.write("/bot/command", bytes(store.serialize_cdr(cmd, "bot_msgs/msg/Command")), log + 2)
            want_x.append(
                [
                    int(np.searchsorted([0.5, 2.0], ranges[0], side="right")),
                    int(ranges[-1] < 1.0),
                    [0, 3, 7].index(mode),
                ]
            )
            want_y.append({1: 0, 2: 1, -1: 2}[cmd_raw])
    spec_file = tmp_path / "bot.yaml"
    spec_file.write_text(ROBOT_SPEC)
    (tr,) = load_traces(bag, spec_file)
    assert tr.x.tolist() == want_x and tr.y.tolist() == want_y
    assert tr.x_cards == (3, 2, 3) and tr.action_names == ("forward", "turn", "stop")
    assert tr.feature_names == ("front", "back", "mode") and tr.stamps_ns[0] == 100 * NS
    assert tr.oracle_probs is None and tr.meta["feature_spec"] == "sonar-bot"
    bad = yaml.safe_load(ROBOT_SPEC)
    bad["features"][0]["field"] = "rangez[0]"
    spec_file.write_text(yaml.safe_dump(bad))
    with pytest.raises(UnknownFeatureError, match="bot_msgs/msg/Sonar has no field 'rangez'"):
        load_traces(bag, spec_file)


def test_per_message_readers_equal_the_vectorised_path():
    """The online path decodes one message at a time with compiled readers (scalar rules, no numpy): on
    values at, around and beyond every edge (NaN and inf included) they give the vectorised path's numbers."""
    d = default_spec().to_dict()
    d["version"] = 2
    d["features"][0] = {"name": "r_bins", "field": "ranges[0]", "bins": [1.0, 2.5, 4.0]}
    d["features"][1] = {"name": "r_ge", "field": "ranges[1]", "threshold": {"op": ">=", "value": 2.0}}
    d["features"][2] = {"name": "r_lt", "field": "ranges[2]", "threshold": {"op": "<", "value": 3.0}}
    spec = FeatureSpec.from_dict(d)
    read = spec.message_reader(spec.perception_topic)
    rng = np.random.default_rng(7)
    special = [1.0, 2.0, 2.5, 3.0, 4.0, 0.0, -1.0, math.nan, math.inf, -math.inf, np.nextafter(2.0, 0.0)]
    for i in range(400):
        ranges = [special[rng.integers(len(special))] if rng.random() < 0.5 else float(rng.uniform(-1, 6))
                  for _ in range(4)]
        intens = rng.integers(0, 2, 4).astype(float)
        msg = _scan(ranges, intens, stamp_ns=(i + 1) * NS)
        cols = spec.topic_columns(spec.perception_topic, [msg])
        assert read(msg) == tuple(int(v) for v in spec.discretize_topic(spec.perception_topic, cols)[0]), ranges
    act = spec.message_action_reader()
    edge = [0.5, -0.5, 0.0, -0.0, 0.49999, 1.0, -1.0, math.nan, math.inf]
    for _ in range(400):
        vx, vy = (edge[rng.integers(len(edge))] if rng.random() < 0.6 else float(rng.uniform(-2, 2))
                  for _ in range(2))
        if rng.random() < 0.2:
            vy = vx if rng.random() < 0.5 else -vx  # |vx| == |vy|: the tie rule
        msg = _twist(vx, vy)
        assert act(msg) == spec.action_from_msg(msg) == int(planar_actions([vx], [vy])[0]), (vx, vy)
