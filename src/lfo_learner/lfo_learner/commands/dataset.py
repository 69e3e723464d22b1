"""``lfo dataset record``: record a demonstration data set with the real pipeline.

``--world grid`` (default), the paper's data set: for each expert, one simulator session over the maps (one
1000-step episode per map), the expert node and the recorder, all real processes over DDS; the recorder writes
one bag per episode, ``<expert>-<map>-<seed>.mcap``, into ``bags/``.

``--world diffdrive``, the robot data set: for each demonstrator, one session over the rooms (one episode of
``--seconds`` of sim time per room, 120 s by default: at least 5 turn onsets of ``alternating``, 20 corners of
``wall_follower`` and 5 waypoint visits of ``patrol`` in every built-in room), into ``bags/diffdrive/``.

The same seeds give the same steps (perceptions, actions, expert states). Log times come from the recorded
/clock (the recorder's ``log_time:=sim``), so a bag lasts its sim time (1000 steps: 100 s); only publish
times (wall clock) differ between two recordings.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

PAPER_EXPERTS = ("rnd", "str", "zz", "seq", "exp")
ROBOT_DEMONSTRATORS = ("alternating", "wall_follower", "patrol", "reactive")
ROBOT_SECONDS = 120.0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="record demonstration data sets")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION")
    dsub.required = True
    r = dsub.add_parser("record", help="record experts x maps with simulator + expert + recorder",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--world", choices=("grid", "diffdrive"), default="grid", help="which world (default grid)")
    r.add_argument("--out", default=None, help="output directory (default bags/, diffdrive: bags/diffdrive/)")
    r.add_argument("--experts", default=None, help="comma-separated experts (grid, default the paper's five) or "
                   "demonstrators (diffdrive, default all four)")
    r.add_argument("--maps", default=None, help="comma-separated maps or rooms (default: the simulator's "
                   "built-in ones)")
    r.add_argument("--steps", type=int, default=1000, help="grid: steps per episode")
    r.add_argument("--seconds", type=float, default=ROBOT_SECONDS, help="diffdrive: sim seconds per episode")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--force", action="store_true", help="replace existing bags of the same names")
    r.set_defaults(func=record)


def record(args: argparse.Namespace) -> int:
    from lfo_learner.tools.processes import ros_env
    from lfo_learner.tools.sessions import builtin_maps, run_session

    world = args.world
    robot = world == "diffdrive"
    if args.steps < 1 or not args.seconds > 0:
        print("lfo dataset record: --steps and --seconds must be positive", file=sys.stderr)
        return 2
    out = Path(args.out or ("bags/diffdrive" if robot else "bags"))
    out.mkdir(parents=True, exist_ok=True)
    default = ROBOT_DEMONSTRATORS if robot else PAPER_EXPERTS
    experts = [e.strip().lower() for e in (args.experts or ",".join(default)).split(",") if e.strip()]
    maps = [m.strip() for m in args.maps.split(",") if m.strip()] if args.maps else builtin_maps(world)
    names = [out / f"{e}-{m}-{args.seed}.mcap" for e in experts for m in maps]
    existing = [p for p in names if p.exists()]
    if existing and not args.force:
        print(f"lfo dataset record: {len(existing)} bag(s) exist already (e.g. {existing[0]}); use --force",
              file=sys.stderr)
        return 2
    for p in existing:
        p.unlink()
    logs = out / ".logs"
    env = ros_env(domain_id=random.SystemRandom().randint(100, 232), log_dir=logs / "roslog")
    t0 = time.monotonic()
    unit = "s of sim time" if robot else "steps"
    per = args.seconds if robot else args.steps
    for e in experts:
        t1 = time.monotonic()
        res = run_session(env=env, log_dir=logs, maps=maps, steps=args.steps, seed=args.seed, expert=e,
                          record_dir=out, tag=e, world=world, seconds=args.seconds)
        if not res.ok:
            print(f"lfo dataset record: {e} failed ({res.code}, {res.codes}); logs in {logs}", file=sys.stderr)
            return 1
        rate = len(maps) * per / max(time.monotonic() - t1, 1e-9)
        print(f"{e}: {len(res.files)} bag(s), {len(maps) * per:g} {unit} at {rate:.0f} {unit.split()[0]}/s")
    print(f"recorded {len(experts) * len(maps)} traces into {out}/ in {time.monotonic() - t0:.1f} s")
    return 0
