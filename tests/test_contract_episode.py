"""The typed Episode of the /lfo contract: wire form, validation and the one step/stamp arithmetic."""

from __future__ import annotations

import json

import pytest

from lfo_msgs_py.codecs import step_stamp_ns
from lfo_msgs_py.episode import Episode, EpisodeError, order_key


def _episode(**kw) -> Episode:
    base = dict(start_stamp_ns=step_stamp_ns(1001, 0.1), steps=1000, step_period=0.1, id="zz-8x8-0-1", index=1,
                map="8x8", map_text="#", expert="zz", seed=0, start=(1, 2), vacuum_size=1)
    base.update(kw)
    return Episode(**base)


def test_round_trip_keeps_every_field_and_unknown_keys():
    ep = _episode()
    assert Episode.from_json(ep.to_json()) == ep
    obj = {**ep.to_dict(), "world": "diffdrive", "room": "r1"}
    back = Episode.from_dict(obj)
    assert back == ep and dict(back.extra) == {"world": "diffdrive", "room": "r1"}
    assert json.loads(back.to_json()) == obj


@pytest.mark.parametrize("period", [0.1, 0.05, 0.001, 1 / 3])
def test_every_simulator_stamp_is_held_by_exactly_its_episode(period):
    steps = 50
    eps = [_episode(start_stamp_ns=step_stamp_ns(1 + k * steps, period), steps=steps, step_period=period, index=k)
           for k in range(3)]
    for k, ep in enumerate(eps):
        for t in range(steps):
            s = step_stamp_ns(1 + k * steps + t, period)
            assert [e.index for e in eps if e.holds(s)] == [k]
            assert ep.step_of(s) == t
            assert abs(ep.stamp_ns(t) - s) <= 1
    # the end is half a period past the last step, so the next episode's first stamp is outside
    assert not eps[0].holds(eps[1].start_stamp_ns) and eps[1].holds(eps[1].start_stamp_ns)
    assert not eps[0].holds(eps[0].start_stamp_ns - 1)


@pytest.mark.parametrize("bad, words", [
    ({"steps": 10, "step_period": 0.1}, "start_stamp_ns"),
    ({"start_stamp_ns": 5, "step_period": 0.1}, "steps"),
    ({"start_stamp_ns": 5, "steps": 10, "step_period": 0.0}, "step_period"),
    ({"start_stamp_ns": 5, "steps": -1, "step_period": 0.1}, "negative"),
    ({"start_stamp_ns": "x", "steps": 10, "step_period": 0.1}, "malformed"),
    ({"start_stamp_ns": 5.5, "steps": 10, "step_period": 0.1}, "not an integer"),
    ({"start_stamp_ns": True, "steps": 10, "step_period": 0.1}, "not an integer"),
])
def test_bad_descriptions_are_refused_with_a_reason(bad, words):
    with pytest.raises(EpisodeError, match=words):
        Episode.from_dict(bad)


def test_not_json_and_not_an_object():
    with pytest.raises(EpisodeError, match="not JSON"):
        Episode.from_json("{")
    with pytest.raises(EpisodeError, match="JSON object"):
        Episode.from_json("[1]")


def test_large_stamps_stay_exact():
    big = 2**62 + 1  # beyond float precision
    assert Episode.from_dict({"start_stamp_ns": big, "steps": 1, "step_period": 0.1}).start_stamp_ns == big
    assert Episode.from_dict({"start_stamp_ns": str(big), "steps": 1, "step_period": 0.1}).start_stamp_ns == big


def test_order_key_sorts_raw_descriptions_and_tolerates_bad_ones():
    a, b = _episode(start_stamp_ns=200, index=0).to_dict(), _episode(start_stamp_ns=100, index=1).to_dict()
    junk = {"id": "x"}
    assert sorted([a, junk, b], key=order_key) == [junk, b, a]
