"""Benchmark: bag -> time-aligned steps for a 360-beam robot, against a bare rosbags read of the same messages.

The file is a synthetic TurtleBot3-style recording (written with :class:`~lfo_learner.bag.writer.BagWriter`):
/scan LaserScan with 360 beams at 5 Hz (inf, 0 and NaN beams), unstamped /cmd_vel Twist at 10 Hz, /odom at
20 Hz, each topic at its own offset. Measured in the same run, best of ``--repeats``:

* ``limit``: rosbags' AnyReader over the /scan and /cmd_vel connections + ``deserialize`` of each message,
  the decoding any loader needs at least (no features, no alignment);
* ``lfo``: ``load_traces(bag, spec)`` with the shipped ``turtlebot3`` spec as fitted on the bag (once, before
  timing): the corridor ahead and 7 sector minima with range limits, bins, actions from
  command bins, steps aligned in time by :class:`~lfo_learner.data.align.StepAligner`;
* ``lfo_incremental``: the same steps by feeding every message to ``StepAligner.push`` one at a time (what
  the learner node does), for comparison.

``ratio`` = steps/s of lfo / limit (>= 1 means no slower than the bare read).

    lfo bench align [--steps 3000] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from lfo_learner.bag.msgdefs import jazzy_typestore
from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.writer import BagWriter
from lfo_learner.data.align import StepAligner
from lfo_learner.data.binning import select_bins
from lfo_learner.data.dataset import fit_spec, load_traces
from lfo_learner.data.spec import FeatureSpec

NS = 1_000_000_000
TOPICS = {"/scan": "sensor_msgs/msg/LaserScan", "/cmd_vel": "geometry_msgs/msg/Twist",
          "/odom": "nav_msgs/msg/Odometry"}


def make_bag(path: Path, steps: int, seed: int) -> None:
    """``steps`` scans (5 Hz) with 10 Hz commands and 20 Hz odometry, unsynchronised."""
    ts = jazzy_typestore()
    T = ts.types
    rng = np.random.default_rng(seed)
    vec = T["geometry_msgs/msg/Vector3"]
    t0 = 1_700_000_000 * NS

    def stamp(ns: int):
        return T["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)

    events: list[tuple[int, str, bytes]] = []
    for k in range(steps):
        t = t0 + 37_000_000 + k * 200_000_000
        r = rng.uniform(0.1, 4.0, 360).astype(np.float32)
        r[rng.random(360) < 0.1] = np.inf
        r[rng.random(360) < 0.02] = 0.0
        r[rng.random(360) < 0.01] = np.nan
        scan = T["sensor_msgs/msg/LaserScan"](
            header=T["std_msgs/msg/Header"](stamp=stamp(t - 2_000_000), frame_id="base_scan"), angle_min=0.0,
            angle_max=2 * math.pi, angle_increment=math.pi / 180, time_increment=0.0, scan_time=0.2,
            range_min=0.12, range_max=3.5, ranges=r, intensities=np.zeros(360, dtype=np.float32))
        events.append((t, "/scan", bytes(ts.serialize_cdr(scan, TOPICS["/scan"]))))
    cmds = [(0.2, 0.0), (0.0, 0.8), (0.0, 0.0), (0.05, -0.6)]
    for k in range(2 * steps + 2):
        t = t0 + 13_000_000 + k * 100_000_000
        v, w = cmds[(k // 15) % 4]
        tw = T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w))
        events.append((t, "/cmd_vel", bytes(ts.serialize_cdr(tw, TOPICS["/cmd_vel"]))))
    odom = T["nav_msgs/msg/Odometry"](
        header=T["std_msgs/msg/Header"](stamp=stamp(t0), frame_id="odom"), child_frame_id="base_footprint",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                             orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
            covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
            linear=vec(x=0.1, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)), covariance=np.zeros(36)))
    odom_bytes = bytes(ts.serialize_cdr(odom, TOPICS["/odom"]))  # content does not matter: the spec skips it
    for k in range(4 * steps):
        events.append((t0 + 5_000_000 + k * 50_000_000, "/odom", odom_bytes))
    events.sort(key=lambda e: e[0])
    with BagWriter(path) as w:
        for topic, typ in TOPICS.items():
            w.add_topic(topic, typ)
        for t, topic, data in events:
            w.write(topic, data, t, t)


def bare_rosbags(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in ("/scan", "/cmd_vel")]
        for conn, _t, raw in reader.messages(connections=conns):
            reader.deserialize(raw, conn.msgtype)
            n += conn.topic == "/scan"
    return n


def incremental(path: Path, spec: FeatureSpec) -> int:
    from lfo_learner.bag.msgdefs import typestore_for

    with BagReader(path) as r:
        al = StepAligner(spec, typestore_for(r.definitions))
        n = 0
        for m in r.messages(spec.topics):
            n += sum(s.ok for s in al.push(m.topic, m.log_time_ns, m.data))
    return n + sum(s.ok for s in al.flush())


def best_of(fn: Callable[[], int], repeats: int) -> tuple[float, int]:
    best, steps = float("inf"), 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        steps = fn()
        best = min(best, time.perf_counter() - t0)
    return best, steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lfo bench align", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=3000, help="scans (steps) in the bag (default 3000)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.steps < 2 or args.repeats < 1:
        ap.error("--steps must be >= 2 and --repeats >= 1")
    spec = FeatureSpec.load("turtlebot3")
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "tb3.mcap"
        make_bag(bag, args.steps, args.seed)
        size = bag.stat().st_size
        # warm-up (typestore and code generation are once per process); the shipped spec learns its bins from
        # the data (supervised bins): the timed loads read with the edges chosen on the bag, as lfo eval does
        # with a model's stored spec
        candidates = fit_spec(bag, spec)
        spec = select_bins(candidates, load_traces(bag, candidates))
        bare_rosbags(bag)
        cases = {
            "limit": lambda: bare_rosbags(bag),
            "lfo": lambda: sum(len(t) for t in load_traces(bag, spec)),
            "lfo_incremental": lambda: incremental(bag, spec),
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
        "ratio_incremental": res["lfo_incremental"]["steps_per_s"] / res["limit"]["steps_per_s"],
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"bag: {args.steps} scans of 360 beams + 10 Hz commands + 20 Hz odometry, {size / 1e6:.1f} MB")
        for name in cases:
            r = res[name]
            print(f"{name:>16}: {r['steps_per_s']:10.0f} steps/s ({r['seconds']:.3f} s for {r['steps']} steps)")
        print(f"ratio lfo / limit: {out['ratio']:.2f} (incremental: {out['ratio_incremental']:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
