"""The ``--rerun MODE [ARG]`` flag of monitor, compare and demo: open the viewer, never hang on it."""

from __future__ import annotations

import argparse
import sys

from stream.cli.common import UsageError
from stream.view.viewer import VIEWERS  # what the viewers leave behind (it imports rerun lazily)

__all__ = ["RERUN_HELP", "VIEWERS", "close_rerun", "open_viewer", "rerun_mode", "rerun_sink"]

RERUN_HELP = "spawn [PORT] | save PATH | serve [PORT[:WEB_PORT]] | connect [URL] | none"


def rerun_mode(spec: list[str] | None, default=("none", None)) -> tuple[str, str | None]:
    if not spec:
        return default
    if len(spec) > 2:
        raise UsageError(f"--rerun takes a mode and at most one argument, not {' '.join(spec)}")
    return spec[0], (spec[1] if len(spec) > 1 else None)


def rerun_sink(args: argparse.Namespace, config=None):
    """The recording and sink for ``--rerun MODE [ARG]``; (None, None) for none. ``config``: the monitor's
    ProcessorConfig (the selection plot shows its selector's signal)."""
    mode, arg = rerun_mode(args.rerun)
    if mode == "none":
        return None, None
    from stream.view.sink import RerunSink

    rec, where = open_viewer(mode, arg, **({} if config is None else {"selector": config.selector}))
    from stream.view.background import BackgroundSink

    return rec, (BackgroundSink(RerunSink(rec, config)) if rec is not None else None)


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


def close_rerun(rec, sink, timeout: float | None = None) -> None:
    """Send what is buffered and close, within a bounded time whatever the viewer does."""
    from stream.view.viewer import CLOSE_TIMEOUT, close_recording

    if rec is None:
        return
    if sink is not None:
        sink.flush()
        sink.send_blueprint()
    timeout = CLOSE_TIMEOUT if timeout is None else timeout
    if not close_recording(rec, timeout):
        print(
            f"kfm: rerun: the viewer did not take the recording within {timeout:g} s; not waiting for it",
            file=sys.stderr,
            flush=True,
        )
