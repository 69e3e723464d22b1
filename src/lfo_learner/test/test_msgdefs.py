"""Message definitions (``lfo_learner.bag.msgdefs``): rosbag2's full-text form and RIHS01 hashes of every
contract type, dependency order, unknown types, and typestores built from a bag's own definitions.

A unit test of the package (run by ``colcon test --packages-select lfo_learner`` and by the top-level pytest).
"""

from __future__ import annotations

import pytest

from lfo_learner.bag.errors import UnknownTypeError
from lfo_learner.bag.msgdefs import (
    SEPARATOR,
    jazzy_typestore,
    message_definition,
    share_dirs,
    type_hash,
    typestore_for,
)
from lfo_learner.bag.writer import BagWriter
from lfo_msgs_py import contract as C

TS = jazzy_typestore()
CONTRACT_TYPES = sorted({t.type for t in C.TOPICS.values()})


@pytest.mark.parametrize("type_name", CONTRACT_TYPES)
def test_definition_is_rosbag2_full_text_and_hash_agrees(type_name):
    encoding, text = message_definition(type_name)
    assert encoding == "ros2msg"
    pkg, _, name = type_name.split("/")
    raw = next(d / pkg / "msg" / f"{name}.msg" for d in share_dirs() if (d / pkg / "msg" / f"{name}.msg").is_file())
    assert text.startswith(raw.read_text())  # root definition first, verbatim (comments included)
    parts = text.split(f"\n{SEPARATOR}\n")
    deps = [p.split("\n", 1)[0] for p in parts[1:]]
    assert all(d.startswith("MSG: ") and d.count("/") == 1 for d in deps)  # pkg/Name, as rosbag2 writes it
    assert len(set(deps)) == len(deps)
    # the full text describes the type completely: parsing it gives the same RIHS01 hash as the .json
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert store.hash_rihs01(type_name) == type_hash(type_name)
    if type_name in TS.fielddefs:  # and, for Jazzy's own types, rosbags' independent store agrees
        assert type_hash(type_name) == TS.hash_rihs01(type_name)
    assert type_hash(type_name).startswith("RIHS01_")


def test_header_dependency_order_follows_rosbag2():
    _enc, text = message_definition("geometry_msgs/msg/TwistStamped")
    deps = [p.split("\n", 1)[0][5:] for p in text.split(f"\n{SEPARATOR}\n")[1:]]
    # depth first, each definition's dependencies in sorted order: Twist (then Vector3), then std_msgs/Header
    assert deps == ["geometry_msgs/Twist", "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"]


def test_unknown_type_is_a_clear_error(tmp_path):
    with pytest.raises(UnknownTypeError, match="no message definition for nosuch_msgs/msg/Thing"):
        message_definition("nosuch_msgs/msg/Thing")
    with pytest.raises(UnknownTypeError, match="not a ROS type name"):
        message_definition("not a type")
    with BagWriter(tmp_path / "a.mcap") as w:
        with pytest.raises(UnknownTypeError):
            w.add_topic("/x", "nosuch_msgs/Thing")


def test_typestore_for_uses_the_bags_definitions():
    text = "int32 a\nstring b\n"
    store = typestore_for({"my_msgs/msg/Thing": ("ros2msg", text)})
    thing = store.types["my_msgs/msg/Thing"](a=5, b="x")
    data = bytes(store.serialize_cdr(thing, "my_msgs/msg/Thing"))
    assert store.deserialize_cdr(data, "my_msgs/msg/Thing").a == 5
    assert "sensor_msgs/msg/LaserScan" in store.fielddefs  # Jazzy types stay available
