"""The ``lfo`` command: one entry point, one subcommand per job.

Subcommands live in :mod:`lfo_learner.commands`; each module exposes ``register(subparsers)`` and does its
heavy imports inside its handlers, so ``lfo --help`` is instant. Exit codes: 0 success, 1 failure, 2 bad
input (unreadable bag or model, bad argument), 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

#: Command modules, in the order ``lfo --help`` lists them.
COMMAND_MODULES = ("demo", "dataset", "bag", "train", "eval", "experiment", "monitor", "viz", "bench")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lfo",
        description="Learning from observation with memory: record experts over ROS 2, learn LfODBN by EM, "
        "predict and perform what the expert would do.",
    )
    from lfo_learner import __version__

    parser.add_argument("--version", action="version", version=f"lfo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"lfo_learner.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a typed learner error no handler caught: its message, never a traceback
        from lfo_learner.errors import LfoLearnerError

        if not isinstance(exc, LfoLearnerError):
            raise
        print(f"lfo {args.command}: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1


if __name__ == "__main__":
    sys.exit(main())
