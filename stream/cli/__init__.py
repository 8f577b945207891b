"""The ``kfm`` command line: ``info``, ``extract``, ``evaluate``, ``replay``, ``monitor``, ``listen``,
``compare``, ``demo``.

Bad input (a malformed file, an impossible ``-k``) prints one line,
``kfm: error: FILE:LINE: reason``, on stderr and exits with status 2.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Sequence

from replay import MocapFormatError
from stream import __version__
from stream.cli import compare, demo, evaluate, export, extract, info, listen, monitor, repair, replay, viewing
from stream.cli.common import Parser, UsageError

__all__ = ["COMMANDS", "build_parser", "main"]

#: The commands in the order ``kfm --help`` lists them: each module has ``add_parser(sub)`` and ``run(args)``.
COMMANDS = (info, extract, evaluate, export, replay, monitor, compare, demo, listen, repair)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="kfm",
        description="Keyframes of skeletal motion: LRI coordinates, PCA and K-means (the thesis method).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Ctrl-C and SIGTERM end every command cleanly, even when started from a script that ignores SIGINT
    # for its background jobs (Python keeps an inherited "ignore")
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    status = _run(args)
    if viewing.VIEWERS.abandoned:  # a viewer holds the recording's gRPC client: exit without waiting for it
        viewing.VIEWERS.close()  # os._exit skips the atexit handler that would
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def _run(args: argparse.Namespace) -> int:
    try:
        return args.run(args)
    except (MocapFormatError, UsageError) as e:
        print(f"kfm: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout closed early (| head): not an error of the command's
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush does not fail
        return 0
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        print(f"kfm: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
