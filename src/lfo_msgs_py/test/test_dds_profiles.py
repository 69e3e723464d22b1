"""lfo's Fast DDS profiles file: what it changes, and when it stays out of the way."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from lfo_msgs_py.dds import OPT_OUT_VAR, PROFILES_FILE, apply_profiles, profiles_wanted

NS = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def _duration(element: ET.Element) -> tuple[str | None, str | None]:
    return element.findtext("p:sec", namespaces=NS), element.findtext("p:nanosec", namespaces=NS)


def test_the_file_ships_and_sets_only_the_two_timings():
    assert PROFILES_FILE.is_file(), "fastdds_profiles.xml is missing from the installed package (package_data)"
    root = ET.parse(PROFILES_FILE).getroot()
    participant = root.find("p:participant", NS)
    writer = root.find("p:data_writer", NS)
    assert participant.get("is_default_profile") == writer.get("is_default_profile") == "true"
    announce = participant.find("p:rtps/p:builtin/p:discovery_config/p:leaseAnnouncement", NS)
    heartbeat = writer.find("p:times/p:heartbeatPeriod", NS)
    assert _duration(announce) == ("0", "500000000")
    assert _duration(heartbeat) == ("0", "100000000")
    # nothing else: no QoS policy a node sets is overridden
    assert [e.tag.split("}")[1] for e in writer] == ["times"]
    assert [e.tag.split("}")[1] for e in participant.find("p:rtps", NS)] == ["builtin"]


def test_applied_to_a_plain_fast_dds_environment(tmp_path):
    for env in ({}, {"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}, {OPT_OUT_VAR: "1"}):
        assert apply_profiles(env, cwd=tmp_path) is True
        assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(PROFILES_FILE)


def test_never_overrides_the_users_choice(tmp_path):
    assert not profiles_wanted({"FASTRTPS_DEFAULT_PROFILES_FILE": "/mine.xml"}, cwd=tmp_path)
    assert not profiles_wanted({"FASTDDS_DEFAULT_PROFILES_FILE": "/mine.xml"}, cwd=tmp_path)
    assert not profiles_wanted({"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}, cwd=tmp_path)
    assert not profiles_wanted({OPT_OUT_VAR: "0"}, cwd=tmp_path)
    (tmp_path / "DEFAULT_FASTRTPS_PROFILES.xml").write_text("<profiles/>")
    assert not profiles_wanted({}, cwd=tmp_path)
    env = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/mine.xml"}
    assert apply_profiles(env, cwd=tmp_path) is False and env == {"FASTRTPS_DEFAULT_PROFILES_FILE": "/mine.xml"}
