"""``lfo bench``: benchmarks that print figures and ratios against a baseline measured in the same run.

* ``em``: LfODBN EM step·iterations per second against hmmlearn's CategoricalHMM, |C| = 4 and 16.
* ``latency``: scan → prediction latency through the learner against a null relay node, and the highest
  scan rate the learner keeps up with.
* ``lockstep``: simulator + expert steps per second over DDS (two real processes).
* ``recorder``: the recorder's highest drop-free message rate on 4 topics.
* ``dataset``: bag → traces steps per second against a bare ``rosbags`` read of the same bag.

Every benchmark lives in :mod:`lfo_learner.benchmarks`; ``lfo bench NAME --help`` lists its options.
"""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (figures, and ratios against a same-run baseline)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    bsub = p.add_subparsers(dest="bench", metavar="NAME")
    bsub.required = True
    em = bsub.add_parser("em", help="EM speed against hmmlearn")
    em.add_argument("--json", action="store_true")
    em.add_argument("--repeats", type=int, default=3)
    em.set_defaults(func=_em)
    lat = bsub.add_parser("latency", help="learner latency against a null relay (real processes over DDS)")
    lat.add_argument("--json", action="store_true")
    lat.add_argument("--pings", type=int, default=1000)
    lat.set_defaults(func=_latency)
    for name, text in _SCRIPTS.items():
        sp = bsub.add_parser(name, help=text, add_help=False, prefix_chars="\x00")  # every option goes on
        sp.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see --help)")
        sp.set_defaults(func=_script, script=name)


#: Benchmarks with their own ``main(argv)``: the name, and the line ``lfo bench --help`` shows.
_SCRIPTS = {
    "lockstep": "simulator + expert lock-step steps/s over DDS",
    "recorder": "recorder's highest drop-free rate on 4 topics",
    "dataset": "bag -> traces steps/s against a bare rosbags read",
}


def _script(args: argparse.Namespace) -> int:
    import importlib

    module = importlib.import_module(f"lfo_learner.benchmarks.{args.script}")
    return int(module.main(list(args.rest)) or 0)


def _em(args: argparse.Namespace) -> int:
    from lfo_learner.benchmarks import em as bench_em

    res = bench_em.run(repeats=args.repeats)
    if args.json:
        print(json.dumps(res))
    else:
        for c in res["cases"]:
            ratio = c["lfo_step_iters_per_s"] / c["hmmlearn_step_iters_per_s"]
            print(f"T={c['T']:>6} |C|={c['states']:>3}: lfo {c['lfo_step_iters_per_s']:>12,.0f}  hmmlearn "
                  f"{c['hmmlearn_step_iters_per_s']:>12,.0f} step·iter/s  (x{ratio:.2f})")
    return 0


def _latency(args: argparse.Namespace) -> int:
    from lfo_learner.benchmarks import latency as bench_latency

    res = bench_latency.run(pings=args.pings)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"relay   p50 {res['relay_p50_us']:8.0f} us  p99 {res['relay_p99_us']:8.0f} us")
        print(f"learner p50 {res['learner_p50_us']:8.0f} us  p99 {res['learner_p99_us']:8.0f} us  "
              f"(x{res['learner_over_relay_p50']:.2f} of the relay at p50)")
        print(f"max drop-free scan rate: {res['max_rate_hz']:.0f} Hz")
    return 0
