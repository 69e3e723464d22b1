"""Benchmark: bag -> dataset loading throughput (steps/s) against a bare rosbags read of the same file.

The file is a synthetic vacuum-world recording written by :func:`lfo_learner.data.dataset.write_bag` (per step
/clock, /lfo/scan, /lfo/cmd_vel, /lfo/expert/state; zstd chunks), so it has the shape of what the recorder
writes. Measured in the same run, best of ``--repeats``:

* ``limit``: rosbags' AnyReader over the scan and cmd_vel connections + ``deserialize`` of each message, the
  decoding work any dataset needs at least (it computes no features, pairs nothing, skips the expert state);
* ``lfo``: ``load_traces(bag)`` with the default spec: features, actions, pairing by stamp, episodes and the
  expert state (JSON) as oracle probabilities;
* ``lfo_no_expert``: the same without the expert-state topic, i.e. the same messages as the limit.

``ratio`` = steps/s of lfo / limit (>= 1 means faster than the bare read).

    lfo bench dataset [--steps 20000] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from lfo_learner.data.dataset import load_traces, write_bag
from lfo_learner.data.spec import FeatureSpec, default_spec
from lfo_learner.data.traces import Trace
from lfo_msgs_py import contract as C


def make_bag(path: Path, steps: int, episodes: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    per = steps // episodes
    traces = [
        Trace(
            x=rng.integers(0, 2, (per, 8)),
            y=rng.integers(0, 5, per),
            x_cards=(2,) * 8,
            n_actions=5,
            oracle_probs=rng.dirichlet(np.ones(5), per),
            meta={"id": f"ep{k}", "map": "bench", "expert": "rnd", "seed": seed + k},
        )
        for k in range(episodes)
    ]
    write_bag(path, traces, step_period=0.001)


def bare_rosbags(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in (C.TOPIC_SCAN, C.TOPIC_CMD_VEL)]
        for conn, _t, raw in reader.messages(connections=conns):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n // 2


def best_of(fn, repeats: int) -> tuple[float, int]:
    best, steps = float("inf"), 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        steps = fn()
        best = min(best, time.perf_counter() - t0)
    return best, steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lfo bench dataset", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20000, help="steps in the bag (default 20000)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    no_expert = FeatureSpec.from_dict({k: v for k, v in default_spec().to_dict().items() if k != "expert_state"})
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench.mcap"
        make_bag(bag, args.steps, args.episodes, args.seed)
        size = bag.stat().st_size
        load_traces(bag)  # warm-up: typestore and code generation are once per process
        bare_rosbags(bag)
        cases = {
            "limit": lambda: bare_rosbags(bag),
            "lfo": lambda: sum(len(t) for t in load_traces(bag)),
            "lfo_no_expert": lambda: sum(len(t) for t in load_traces(bag, no_expert)),
        }
        res = {}
        for name, fn in cases.items():
            dt, steps = best_of(fn, args.repeats)
            res[name] = {"seconds": dt, "steps": steps, "steps_per_s": steps / dt}
    out = {
        "bag_steps": args.steps,
        "bag_bytes": size,
        **res,
        "ratio": res["lfo"]["steps_per_s"] / res["limit"]["steps_per_s"],
        "ratio_no_expert": res["lfo_no_expert"]["steps_per_s"] / res["limit"]["steps_per_s"],
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"bag: {args.steps} steps, {size / 1e6:.1f} MB")
        for name in cases:
            r = res[name]
            print(f"{name:>14}: {r['steps_per_s']:10.0f} steps/s ({r['seconds']:.3f} s for {r['steps']} steps)")
        print(f"ratio lfo / limit: {out['ratio']:.2f} (without expert state: {out['ratio_no_expert']:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
