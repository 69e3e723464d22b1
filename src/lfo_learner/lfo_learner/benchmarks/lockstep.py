"""Benchmark: lock-step steps per second of simulator + expert over Fast DDS (two real processes).

Prints the steps/s the simulator measured (from its first scan to its last applied action) per map, for
each expert. Aim: >= 500 steps/s, so the paper's 35 traces of 1000 steps record in about a minute.

    lfo bench lockstep [--steps 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import random
import re
import tempfile
from pathlib import Path

from lfo_learner.errors import BenchmarkError
from lfo_learner.tools.processes import NodeProcess, node_command, ros_env


def run(expert: str, map_name: str, steps: int, workdir: Path, domain: int) -> dict:
    env = ros_env(domain_id=domain, log_dir=workdir / "roslog")
    ex = NodeProcess(node_command("lfo_sim", "expert", {"expert": expert}), env=env,
                     log_path=workdir / f"expert-{expert}-{map_name}.log").start()
    sim = NodeProcess(node_command("lfo_sim", "simulator", {"map": map_name, "steps": steps, "expert": expert}),
                      env=env, log_path=workdir / f"sim-{expert}-{map_name}.log").start()
    try:
        code = sim.wait(600)
    finally:
        sim.stop()
        ex.stop()
    m = re.search(r"episode 0 done: (\{.*?\}) counts (\{.*?\})", sim.output())
    if code != 0 or not m:
        raise BenchmarkError(f"simulator failed ({code}):\n{sim.output()[-2000:]}")
    summary, counts = json.loads(m.group(1)), json.loads(m.group(2))
    return {"expert": expert, "map": map_name, "steps": steps, "steps_per_s": summary["steps_per_s"],
            "timeouts": counts["timeouts"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lfo bench lockstep", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--experts", default="rnd,exp")
    ap.add_argument("--maps", default="8x8,32x32")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from lfo_sim.experts.registry import expert_class
    from lfo_sim.maps import load_map

    experts, maps = args.experts.split(","), args.maps.split(",")
    try:  # bad names are bad input (exit 2), not a simulator that failed
        for e in experts:
            expert_class(e)
        for m in maps:
            load_map(m)
    except ValueError as exc:
        ap.exit(2, f"lfo bench lockstep: {exc}\n")
    domain = random.SystemRandom().randint(100, 232)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for e in experts:
            for m in maps:
                rows.append(run(e, m, args.steps, Path(tmp), domain))
    out = {"cases": rows, "min_steps_per_s": min(r["steps_per_s"] for r in rows)}
    if args.json:
        print(json.dumps(out))
    else:
        for r in rows:
            print(f"{r['expert']:>4} {r['map']:>8}: {r['steps_per_s']:8.1f} steps/s ({r['timeouts']} timeouts)")
        print(f"min: {out['min_steps_per_s']:.1f} steps/s (aim >= 500)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
