"""``lfo bench``: benchmarks that print figures and ratios against a baseline measured in the same run.

* ``em``: LfODBN EM step·iterations per second against hmmlearn's CategoricalHMM, |C| = 4 and 16.
* ``latency``: scan → prediction latency through the learner against a null relay node, in interleaved
  rounds (the medians of the per-round learner/relay ratios, with their spread), and the highest scan rate
  the learner keeps up with.
* ``lockstep``: simulator + expert steps per second over DDS (two real processes).
* ``recorder``: the recorder's highest drop-free message rate on 4 topics.
* ``dataset``: bag → traces steps per second against a bare ``rosbags`` read of the same bag.
* ``viz``: lock-step steps per second with and without ``lfo viz`` (and a Foxglove client) attached.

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
    em.add_argument("--repeats", type=_positive_int, default=7, help="interleaved rounds (default 7)")
    em.add_argument("--threads", type=_em_threads, default=(1,), metavar="N,N",
                    help="threads per side, pinned on both (default 1)")
    em.add_argument("--no-features", action="store_true", help="leave out the cpt=features and recommended-CPT rows")
    em.set_defaults(func=_em)
    lat = bsub.add_parser("latency", help="learner latency against a null relay (real processes over DDS)")
    lat.add_argument("--json", action="store_true")
    lat.add_argument("--pings", type=_positive_int, default=5000,
                     help="pings per target over all rounds (p99 is taken over them; default 5000)")
    lat.add_argument("--rounds", type=_positive_int, default=10,
                     help="alternating relay/learner rounds (ABBA order; default 10)")
    lat.add_argument("--rates", type=_rates, default=None, metavar="HZ,HZ,...",
                     help="open-loop scan rates tried for max_rate_hz (default 250,500,1000,2000,4000)")
    lat.add_argument("--flood-seconds", type=float, default=2.0, help="seconds per open-loop rate (default 2)")
    lat.add_argument("--domain", type=int, default=None, choices=range(0, 233), metavar="ID",
                     help="ROS domain of the benchmark's processes (default: a random one in 100-232)")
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
    "viz": "lock-step steps/s with and without lfo viz subscribed",
    "align": "robot bags -> time-aligned steps/s against a bare rosbags read",
    "cluster": "LfODBN EM step·iter/s on 1 and 2 loopback Dask workers against one process",
}


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not >= 1")
    return value


def _rates(text: str) -> tuple[float, ...]:
    try:
        rates = tuple(float(r) for r in text.split(",") if r.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of rates in Hz") from None
    if not rates or any(r <= 0 for r in rates):
        raise argparse.ArgumentTypeError(f"{text!r}: rates must be > 0 Hz")
    return rates


def _script(args: argparse.Namespace) -> int:
    import importlib

    module = importlib.import_module(f"lfo_learner.benchmarks.{args.script}")
    return int(module.main(list(args.rest)) or 0)


def _em_threads(text: str) -> tuple[int, ...]:
    from lfo_learner.benchmarks import em as bench_em

    return bench_em._threads(text)


def _em(args: argparse.Namespace) -> int:
    import sys

    from lfo_learner.benchmarks import em as bench_em

    try:
        res = bench_em.run(repeats=args.repeats, threads=args.threads, features=not args.no_features)
    except ValueError as exc:
        print(f"lfo bench em: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(res) if args.json else bench_em.format_text(res))
    return 0


def _latency(args: argparse.Namespace) -> int:
    import sys

    from lfo_learner.benchmarks import latency as bench_latency

    if args.pings < args.rounds:
        print(f"lfo bench latency: --pings {args.pings} is fewer than --rounds {args.rounds} (one ping per round "
              "at least)", file=sys.stderr)
        return 2
    if args.flood_seconds <= 0:
        print(f"lfo bench latency: --flood-seconds must be > 0 (got {args.flood_seconds})", file=sys.stderr)
        return 2
    res = bench_latency.run(pings=args.pings, rounds=args.rounds, rates=args.rates or bench_latency.DEFAULT_RATES,
                            flood_seconds=args.flood_seconds, domain=args.domain)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"relay   p50 {res['relay_p50_us']:8.0f} us  p99 {res['relay_p99_us']:8.0f} us  "
              f"({res['pings_per_target']} pings in {len(res['rounds'])} rounds)")
        print(f"learner p50 {res['learner_p50_us']:8.0f} us  p99 {res['learner_p99_us']:8.0f} us")
        for q in ("p50", "p99"):
            lo, hi = res[f"ratio_{q}_iqr"]
            print(f"learner/relay {q}: median of per-round ratios x{res[f'ratio_{q}_median']:.2f} "
                  f"(quartiles {lo:.2f}-{hi:.2f}, range {res[f'ratio_{q}_min']:.2f}-{res[f'ratio_{q}_max']:.2f}; "
                  "aim <= 1.20)")
        print(f"max drop-free scan rate: {res['max_rate_hz']:.0f} Hz")
    return 0
