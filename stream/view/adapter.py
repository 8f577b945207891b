"""The view as an adapter: :class:`RerunConfig` opens a Rerun recording (``--rerun MODE [ARG]``) and
gives the :class:`~stream.view.background.BackgroundSink` that logs to it off the processing path, so
that the loop opens and closes it as it does every sink (:func:`stream.loop.open_adapters`,
:func:`stream.loop.serve`), each within a bound."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from stream.live.config import ProcessorConfig
from stream.live.ports import Warn
from stream.view.background import BackgroundSink
from stream.view.viewer import CLOSE_TIMEOUT, ViewerUnavailable, open_recording

__all__ = ["RerunConfig"]


@dataclass(frozen=True)
class RerunConfig:
    """Where the view goes: ``mode`` and ``arg`` as :func:`~stream.view.viewer.open_recording` takes
    them (``save PATH``, ``spawn [PORT]``, ``serve [PORT[:WEB_PORT]]``, ``connect [URL]``); the
    ``processor``'s selector's signal in the selection plot; a first layout with a tab for each of
    ``streams``. A viewer that cannot be started or reached is one line to ``warn`` and the view
    shows nothing (``required``: ViewerUnavailable instead); a bad argument is ValueError. The
    recording is closed within ``close_timeout`` s."""

    mode: str
    arg: str | None = None
    processor: ProcessorConfig | None = None
    streams: tuple[str, ...] = ()
    required: bool = False
    close_timeout: float = CLOSE_TIMEOUT

    def open(self, context: Any = None, warn: Warn | None = None) -> BackgroundSink:
        from stream.view.sink import RerunSink

        say = warn or (lambda line: None)
        selector = {} if self.processor is None else {"selector": self.processor.selector.name}
        try:
            rec, where = open_recording(self.mode, self.arg, blueprint_streams=list(self.streams), **selector)
        except ViewerUnavailable as e:
            if self.required:
                raise
            say(f"rerun: {e}; going on without the viewer")
            return BackgroundSink(None, address="no viewer")
        if rec is None:  # --rerun none
            return BackgroundSink(None, address="none")
        say(where)
        address = f"{self.mode} {self.arg}" if self.arg else self.mode
        view = RerunSink(rec, self.processor)
        return BackgroundSink(
            view, recording=rec, address=address, where=where, close_timeout=self.close_timeout, warn=say
        )
