"""Benchmark: the highest message rate on 4 topics at which the recorder drops nothing.

A driver (this process) publishes LaserScan messages round-robin on 4 topics at a total rate R for a few
seconds; the recorder (a real process) records them; the bag is counted. R doubles until a message is
missing. Aim: at least 2 kHz in total. Prints figures (``--json`` for one JSON object).

    lfo bench recorder [--seconds 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import tempfile
import time
from pathlib import Path

from lfo_learner.tools.processes import NodeProcess, node_command, ros_env
from lfo_msgs_py.dds import apply_profiles

TOPICS = [f"/bench/scan{i}" for i in range(4)]


def one_rate(rate: float, seconds: float, tmp: Path, env: dict, node, pubs) -> dict:
    from lfo_learner.bag.reader import BagReader
    from lfo_msgs_py.codecs import encode_scan

    out = tmp / f"rate-{int(rate)}"
    rec = NodeProcess(node_command("lfo_learner", "recorder", {"output_dir": str(out), "topics": TOPICS,
                                                               "split": "session", "discovery_period": 0.1}),
                      env=env, log_path=tmp / f"recorder-{int(rate)}.log").start()
    try:
        deadline = time.monotonic() + 60
        while any(p.get_subscription_count() < 1 for p in pubs) and time.monotonic() < deadline:
            time.sleep(0.05)
        n = int(rate * seconds)
        msg = encode_scan([1, 2, 3, 4], [False, True, False, False], 1, 10)
        t0 = time.perf_counter()
        for i in range(n):
            target = t0 + i / rate
            while time.perf_counter() < target:
                pass
            msg.header.stamp.nanosec = i
            pubs[i % 4].publish(msg)
        elapsed = time.perf_counter() - t0
        for p in pubs:
            p.wait_for_all_acked(__import__("rclpy").duration.Duration(seconds=10))
    finally:
        rec.stop()
    files = sorted(out.glob("*.mcap"))
    with BagReader(files[0]) as r:
        counts = {t: r.topics[t].count if t in r.topics else 0 for t in TOPICS}
    got = sum(counts.values())
    return {"rate_hz": rate, "sent": n, "recorded": got, "achieved_hz": round(n / elapsed, 1), "ok": got == n}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lfo bench recorder", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--start", type=float, default=500.0)
    ap.add_argument("--max", type=float, default=16000.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import LaserScan

    from lfo_msgs_py.contract import QOS_STREAM
    from lfo_msgs_py.qos import qos_profile

    env = ros_env(domain_id=random.SystemRandom().randint(100, 232))
    with tempfile.TemporaryDirectory() as tmpd:
        env["ROS_LOG_DIR"] = str(Path(tmpd) / "roslog")
        os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")})
        apply_profiles()  # the same DDS timings as every lfo node
        rclpy.init()
        node = Node("recorder_bench")
        pubs = [node.create_publisher(LaserScan, t, qos_profile(QOS_STREAM)) for t in TOPICS]
        rows = []
        try:
            rate = args.start
            while rate <= args.max:
                row = one_rate(rate, args.seconds, Path(tmpd), env, node, pubs)
                rows.append(row)
                if not args.json:
                    print(f"{rate:>8.0f} Hz on 4 topics: sent {row['sent']}, recorded {row['recorded']}"
                          f" ({'ok' if row['ok'] else 'DROPPED'}), achieved {row['achieved_hz']} Hz")
                if not row["ok"]:
                    break
                rate *= 2
        finally:
            node.destroy_node()
            rclpy.shutdown()
    best = max((r["achieved_hz"] for r in rows if r["ok"]), default=0.0)
    if args.json:
        print(json.dumps({"cases": rows, "max_drop_free_hz": best}))
    else:
        print(f"max drop-free total rate: {best:.0f} Hz (aim >= 2000)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
