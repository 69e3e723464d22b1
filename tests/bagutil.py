"""Helpers shared by the bag tests: a Jazzy typestore, random messages of any type, CDR bytes, synthetic traces.

Messages are built and serialised with rosbags' typestore, so bag tests need no rclpy. One module so the
writer, reader, routing, fuzz, recovery and dataset tests build their inputs the same way.
"""

from __future__ import annotations

import numpy as np

from lfo_learner.bag.msgdefs import message_definition, typestore_for
from lfo_learner.data.traces import Trace
from lfo_msgs_py import contract as C

NS = 1_000_000_000
CONTRACT_TYPES = sorted({t.type for t in C.TOPICS.values()})
#: Jazzy's types plus the contract's own (lfo_interfaces, tf2_msgs), from their installed definitions.
TS = typestore_for({t: message_definition(t) for t in CONTRACT_TYPES})


def random_message(type_name: str, rng: np.random.Generator, store=TS):
    """A random instance of any type of the store (all fields filled, sequences of 0..3 elements)."""
    from rosbags.typesys.base import Nodetype

    ints = {"int8": 7, "int16": 15, "int32": 31, "int64": 62, "uint8": 8, "uint16": 16, "uint32": 32, "uint64": 63}
    np_dtype = {
        "bool": np.bool_,
        "byte": np.uint8,
        "char": np.uint8,
        "int8": np.int8,
        "uint8": np.uint8,
        "int16": np.int16,
        "uint16": np.uint16,
        "int32": np.int32,
        "uint32": np.uint32,
        "int64": np.int64,
        "uint64": np.uint64,
        "float32": np.float32,
        "float64": np.float64,
    }

    def scalar(t: str):
        if t == "bool":
            return bool(rng.integers(0, 2))
        if t in ("byte", "char"):
            return int(rng.integers(0, 128))
        if t in ints:
            bits = ints[t]
            lo = -(2**bits) if t.startswith("int") else 0
            return int(rng.integers(lo, 2**bits - 1))
        if t == "string":
            return "".join(chr(int(c)) for c in rng.integers(97, 123, int(rng.integers(0, 12))))
        return float(np.float32(rng.normal() * 10)) if t == "float32" else float(rng.normal() * 10)

    def value(desc):
        kind = desc[0]
        if kind == Nodetype.BASE:
            return scalar(desc[1][0])
        if kind == Nodetype.NAME:
            return build(desc[1])
        sub, count = desc[1]
        n = count if kind == Nodetype.ARRAY else int(rng.integers(0, 4))
        if sub[0] == Nodetype.BASE and sub[1][0] != "string":
            return np.array([scalar(sub[1][0]) for _ in range(n)], dtype=np_dtype[sub[1][0]])
        return [value(sub) for _ in range(n)]

    def build(t: str):
        fields = store.fielddefs[t][1]
        return store.types[t](**{name: value(desc) for name, desc in fields})

    return build(type_name)


def serialize(msg, type_name: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, type_name))


def make_vacuum_traces(n_traces: int = 3, steps: int = 50, seed: int = 0, oracle: bool = True) -> list[Trace]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_traces):
        x = rng.integers(0, 2, (steps, 8))
        y = rng.integers(0, 5, steps)
        probs = rng.dirichlet(np.ones(5), steps) if oracle else None
        meta = {"id": f"ep{k}", "map": f"map{k % 2}", "expert": "zz", "seed": seed + k}
        out.append(Trace(x=x, y=y, x_cards=(2,) * 8, n_actions=5, oracle_probs=probs, meta=meta))
    return out
