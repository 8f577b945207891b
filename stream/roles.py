"""The adapters' roles: which of the core's values each one takes.

The monitor returns an :class:`~stream.live.observations.Output` and calls no adapter;
:meth:`Roles.deliver` hands it out: the frame taps (a recorder) get the skeletons, frames, events
and ends; the view gets the skeletons and everything it draws; the event sinks publish the events;
``warn`` says the problems. Each adapter's role is the protocol it satisfies
(:mod:`stream.live.ports`), so an adapter that is a tap and a sink takes both shares.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from stream.live.events import LiveEvent
from stream.live.observations import (
    Accepted,
    Arrived,
    Emitted,
    Ended,
    Labelled,
    Output,
    Problem,
    Refitted,
    Scored,
    Timed,
)
from stream.live.ports import EventSink, FrameTap, TakeKeeper, ViewSink, Warn

__all__ = ["Roles"]


def _quiet(line: str) -> None:
    pass


@dataclass(frozen=True)
class Roles:
    """The opened adapters by role, and where problem lines go."""

    publishers: tuple[EventSink, ...] = ()
    taps: tuple[FrameTap, ...] = ()
    view: ViewSink | None = None
    warn: Warn = _quiet

    @classmethod
    def of(cls, sinks: Sequence[Any], warn: Warn = _quiet, view: ViewSink | None = None) -> Roles:
        """The roles of opened ``sinks``: its event sinks, its frame taps, and its view (a
        :class:`~stream.view.adapter.RerunConfig`'s) unless ``view`` is given."""
        return cls(
            tuple(s for s in sinks if isinstance(s, EventSink)),
            tuple(s for s in sinks if isinstance(s, FrameTap)),
            view or next((s for s in sinks if isinstance(s, ViewSink)), None),
            warn,
        )

    @property
    def watching(self) -> bool:
        """Someone takes what a viewer shows: the monitor is to be ``watched``."""
        return self.view is not None

    def deliver(self, out: Output) -> list[LiveEvent]:
        """Every observation to the adapters whose role takes it, in order; then the events to
        every event sink, and the streams released to the sinks that keep takes. Returns those events."""
        taps, view = self.taps, self.view
        released = []  # streams another monitor runs now: told to the sinks that keep takes, after the events
        for o in out.observations:
            if isinstance(o, Arrived):
                for tap in taps:
                    tap.frames(o.stream, o.seq, o.positions, o.rotations)
            elif isinstance(o, Emitted):
                for tap in taps:
                    tap.events(o.events)
                if view is not None:
                    view.events(o.events)
            elif isinstance(o, Problem):
                self.warn(o.line)
            elif isinstance(o, Accepted):
                for tap in taps:
                    tap.skeleton(o.msg)
                if view is not None:
                    m = o.msg
                    view.skeleton(m.stream, m.skeleton, m.fps, m.metres_per_unit)
            elif isinstance(o, Ended):
                for tap in taps:
                    tap.end(o.stream)
                if o.released:
                    released.append(o.stream)
            elif view is None:
                continue
            elif isinstance(o, Labelled):
                view.frames(o.stream, o.seq, o.positions, o.y, o.labels, o.pca_dims)
            elif isinstance(o, Scored):
                view.scores(o.stream, o.seq, o.scores)
            elif isinstance(o, Refitted):
                view.refit(o.stream, o.seq, o.centres)
            elif isinstance(o, Timed):
                view.timing(o.stream, o.seq, o.latency_ms, o.rate)
        events = out.events
        if events:
            for sink in self.publishers:
                sink.publish(events)
        if released:
            for sink in self.publishers:
                if isinstance(sink, TakeKeeper):
                    for stream in released:
                        sink.released(stream)
        return events
