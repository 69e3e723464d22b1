"""``lfo bag``: inspect and repair bags without ROS.

* ``lfo bag info FILE... [--json]``: like ``ros2 bag info`` (files, size, duration, start/end, messages,
  topics with types and counts) plus the episodes (id, map, expert, seed, steps). A damaged file gets a
  one-line reason and exit code 2, with the ``lfo bag recover`` command that repairs it.
* ``lfo bag recover FILE [-o OUT] [--json]``: rebuild a file the recorder did not finish (SIGKILL, power
  loss) or that was damaged, from every intact chunk; OUT defaults to FILE with ``.recovered.mcap``. The
  report counts what was kept and dropped (messages, chunks, metadata); FILE is one .mcap file (``lfo bag
  info DIR`` names the damaged file of a rosbag2 directory).
"""

from __future__ import annotations

import argparse
import json
import sys

EXIT_OK, EXIT_BAD_INPUT = 0, 2


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``bag`` and its subcommands to the ``lfo`` parser."""
    p = sub.add_parser(
        "bag",
        help="inspect (info) and repair (recover) bags",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    bsub = p.add_subparsers(dest="bag_command", metavar="SUBCOMMAND")
    bsub.required = True
    info = bsub.add_parser("info", help="show what a bag holds (like ros2 bag info, plus episodes)")
    info.add_argument("files", nargs="+", metavar="FILE", help=".mcap file or rosbag2 directory")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=cmd_info)
    rec = bsub.add_parser("recover", help="rebuild an unfinished or damaged recording from its intact chunks")
    rec.add_argument("file", metavar="FILE", help="the damaged .mcap file (one file, not a directory)")
    rec.add_argument("-o", "--output", metavar="OUT", help="output file (default: FILE.recovered.mcap)")
    rec.add_argument("-f", "--force", action="store_true", help="overwrite OUT if it exists")
    rec.add_argument("--json", action="store_true", help="print the report as JSON")
    rec.set_defaults(func=cmd_recover)


def cmd_info(args: argparse.Namespace) -> int:
    from lfo_learner.bag.errors import BagError, TruncatedBagError
    from lfo_learner.bag.info import bag_info, format_info

    code = EXIT_OK
    results: list[dict] = []
    for i, path in enumerate(args.files):
        try:
            info = bag_info(path)
        except FileNotFoundError as exc:
            _err(f"{exc}")
            results.append({"path": path, "error": str(exc)})
            code = EXIT_BAD_INPUT
            continue
        except OSError as exc:  # e.g. a name longer than the file system allows, no permission
            _err(f"cannot open {path}: {exc.strerror or exc}")
            results.append({"path": path, "error": exc.strerror or str(exc)})
            code = EXIT_BAD_INPUT
            continue
        except BagError as exc:
            recover_cmd = _recover_command(path, exc)
            if isinstance(exc, TruncatedBagError):
                _err(str(exc))
            else:
                hint = f" (if it is a recording, repair it with: {recover_cmd})" if recover_cmd else ""
                _err(f"{path} is damaged or not a ROS 2 bag: {exc}{hint}")
            results.append({"path": path, "error": str(exc), **({"recover": recover_cmd} if recover_cmd else {})})
            code = EXIT_BAD_INPUT
            continue
        results.append(info)
        if not args.json:
            if i:
                print()
            print(format_info(info))
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else results, indent=2, default=str))
    return code


def _recover_command(path: str, exc: Exception) -> str:
    """The ``lfo bag recover`` command that can repair what ``exc`` is about, or "" if recover cannot help.

    Why not just ``path``: recover takes one .mcap file, and for a rosbag2 directory the damaged file is
    one of those inside it (the reader names it in ``exc.file``); an empty file has nothing to recover.
    """
    from pathlib import Path

    if getattr(exc, "recoverable", True) is False:
        return ""
    target = getattr(exc, "file", None) or path
    try:
        return f"lfo bag recover {target}" if Path(target).is_file() else ""
    except OSError:
        return ""


def cmd_recover(args: argparse.Namespace) -> int:
    from lfo_learner.bag.errors import BagError
    from lfo_learner.bag.recover import recover

    try:
        report = recover(args.file, args.output, overwrite=args.force)
    except FileNotFoundError as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    except FileExistsError as exc:
        _err(f"{exc}")
        return EXIT_BAD_INPUT
    except OSError as exc:  # a name too long, no permission, a full disk
        _err(f"cannot recover {args.file}: {exc.strerror or exc}")
        return EXIT_BAD_INPUT
    except (BagError, ValueError) as exc:
        _err(f"cannot recover {args.file}: {exc}")
        return EXIT_BAD_INPUT
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.summary())
    return EXIT_OK


def _err(msg: str) -> None:
    print(f"lfo bag: {msg}", file=sys.stderr)
