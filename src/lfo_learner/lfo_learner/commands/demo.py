"""``lfo demo``: the main job, end to end, as real processes over DDS.

Stage 1 (world and experts): simulator + expert for a few episodes on the built-in maps, then a summary of
what happened (steps, dirt cleaned, path length). Later stages record, train and predict.
"""

from __future__ import annotations

import argparse
import json
import random
import re
import sys
import time
from pathlib import Path

from lfo_learner.processes import NodeProcess, node_command, ros_env, stop_all


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job end to end (real ROS 2 processes)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--expert", default="zz", help="expert to learn from: rnd, str, zz, seq, exp (default zz)")
    p.add_argument("--maps", default="8x8,8x8-2,8x8-3", help="comma-separated maps, one episode each")
    p.add_argument("--steps", type=int, default=300, help="steps per episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/demo", help="directory for logs, bags, model and plots")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: random 100..232)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else random.SystemRandom().randint(100, 232)
    env = ros_env(domain_id=domain, log_dir=out / "roslog")
    maps = [m for m in args.maps.split(",") if m]
    print(f"[demo] ROS_DOMAIN_ID={domain}, logs in {out}/")
    procs = [
        NodeProcess(node_command("lfo_sim", "expert", {"expert": args.expert, "seed": args.seed}), name="expert",
                    env=env, log_path=out / "expert.log"),
        NodeProcess(node_command("lfo_sim", "simulator", {
            "map": ",".join(maps), "episodes": len(maps), "steps": args.steps, "seed": args.seed,
            "expert": args.expert}), name="simulator", env=env, log_path=out / "simulator.log"),
    ]
    t0 = time.monotonic()
    try:
        for p in procs:
            p.start()
        code = procs[1].wait(timeout=600)
    finally:
        codes = stop_all(procs)
    summaries = [json.loads(m) for m in re.findall(r"episode \d+ done: (\{.*?\}) counts", procs[1].output())]
    print(f"[demo] {args.expert} on {len(summaries)} episode(s) in {time.monotonic() - t0:.1f} s")
    print(f"{'episode':<22}{'steps':>7}{'dirt':>9}{'path':>7}{'steps/s':>9}")
    for s in summaries:
        print(f"{s['episode']:<22}{s['steps']:>7}{s['dirt_cleaned']:>5}/{s['dirt_total']:<3}{s['path_length']:>7}"
              f"{s['steps_per_s']:>9.0f}")
    if code != 0 or any(c not in (0,) for c in codes.values()):
        print(f"[demo] a process failed: simulator exit {code}, {codes}; see {out}/*.log", file=sys.stderr)
        return 1
    return 0
