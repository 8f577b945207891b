"""The ``--rerun MODE [ARG]`` flag of monitor, compare and demo: open the viewer, never hang on it."""

from __future__ import annotations

import sys

from stream.cli.common import UsageError
from stream.view.viewer import VIEWERS  # what the viewers leave behind (it imports rerun lazily)

__all__ = ["RERUN_HELP", "VIEWERS", "close_rerun", "open_viewer", "rerun_mode"]

RERUN_HELP = "spawn [PORT] | save PATH | serve [PORT[:WEB_PORT]] | connect [URL] | none"


def rerun_mode(spec: list[str] | None, default=("none", None)) -> tuple[str, str | None]:
    if not spec:
        return default
    if len(spec) > 2:
        raise UsageError(f"--rerun takes a mode and at most one argument, not {' '.join(spec)}")
    return spec[0], (spec[1] if len(spec) > 1 else None)


def open_viewer(mode: str, arg: str | None, required: bool = False, **kwargs):
    """``open_recording``; a viewer that cannot be started or reached is one line, and then the command goes
    on without it (exit 2 if ``required``). Returns (recording or None, where)."""
    from stream.view.viewer import ViewerUnavailable, open_recording

    try:
        rec, where = open_recording(mode, arg, **kwargs)
    except ValueError as e:
        raise UsageError(str(e)) from None
    except ViewerUnavailable as e:
        if required:
            raise UsageError(f"rerun: {e}") from None
        print(f"kfm: rerun: {e}; going on without the viewer", file=sys.stderr, flush=True)
        return None, ""
    if where:
        print(f"kfm: {where}", file=sys.stderr, flush=True)
    return rec, where


def close_rerun(rec, timeout: float | None = None) -> None:
    """Send what is buffered and close a recording a command logs to itself (kfm compare), within a
    bounded time whatever the viewer does (a live view closes itself: stream.view.background)."""
    from stream.view.viewer import CLOSE_TIMEOUT, close_recording

    if rec is None:
        return
    timeout = CLOSE_TIMEOUT if timeout is None else timeout
    if not close_recording(rec, timeout):
        print(
            f"kfm: rerun: the viewer did not take the recording within {timeout:g} s; not waiting for it",
            file=sys.stderr,
            flush=True,
        )
