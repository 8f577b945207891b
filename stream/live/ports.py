"""The core's ports: what a source, an event sink and a view sink must offer, as protocols.

Adapters live outside the core (:mod:`stream.sources`, :mod:`stream.sinks`,
:mod:`stream.view`); the monitor and the server loop only know these shapes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

from numpy.typing import NDArray

from replay.skeleton import Skeleton
from replay.wire import SkeletonMessage
from stream.live.events import LiveEvent

if TYPE_CHECKING:
    from stream.live.monitor import Monitor

__all__ = ["EventSink", "FrameTap", "Source", "ViewSink"]


class Source(Protocol):
    """Bytes in: binds where it is told, and hands what is waiting to the monitor in one batch."""

    @property
    def name(self) -> str:
        """The key under which serve()'s ``ready()`` reports where it bound."""
        ...

    @property
    def address(self) -> object:
        """Where it bound: an endpoint, a port."""
        ...

    def pollable(self) -> object:
        """What a ``zmq.Poller`` waits on: a ZeroMQ socket or a plain socket."""
        ...

    def drain(self, monitor: Monitor, limit: int) -> int:
        """Hand what is waiting (up to ``limit`` messages) to ``monitor``; how many there were."""
        ...

    def tick(self, monitor: Monitor, now: float) -> None:
        """Called about ten times a second: time-based work, such as ending a stream whose
        sender fell silent (``now`` in perf_counter seconds). Most sources do nothing."""
        ...

    def leftover(self) -> int:
        """At shutdown, once the time to process is up: read what is still waiting without
        processing it, and say how many frames that was (so none is lost silently)."""
        ...

    def close(self) -> None: ...


class EventSink(Protocol):
    """Live events out: every batch the monitor emits, in order (keyframes, and candidates and
    retractions when they are on; a sink that wants only committed keys takes the
    :class:`~stream.live.events.KeyframeEvent` values)."""

    @property
    def name(self) -> str:
        """The key under which serve()'s ``ready()`` reports its address."""
        ...

    @property
    def address(self) -> object:
        """Where it publishes or sends to."""
        ...

    def publish(self, events: Sequence[LiveEvent]) -> None: ...

    def close(self) -> None: ...


class FrameTap(Protocol):
    """Every accepted frame as it arrives, before processing (a recorder): each stream's skeleton
    message, its frames (seq (n,), positions (n, J, 3) in file units) and its end."""

    def skeleton(self, msg: SkeletonMessage) -> None: ...

    def frames(self, stream: str, seq: NDArray, positions: NDArray) -> None: ...

    def end(self, stream: str) -> None: ...


class ViewSink(Protocol):
    """Everything a viewer shows of each stream: its skeleton, every labelled frame and score,
    each refit, the processing latency and the events. Positions are (n, J, 3) in file units,
    ``y`` (n, pca_dims) PCA coordinates, times in ms."""

    def skeleton(self, stream: str, skeleton: Skeleton, fps: float, metres_per_unit: float) -> None: ...

    def frames(
        self, stream: str, seq: NDArray, positions: NDArray, y: NDArray, labels: NDArray, pca_dims: int
    ) -> None: ...

    def scores(self, stream: str, seq: NDArray, scores: NDArray) -> None: ...

    def refit(self, stream: str, seq: int, centres: NDArray) -> None: ...

    def timing(self, stream: str, seq: NDArray, latency_ms: NDArray, rate: float) -> None: ...

    def events(self, events: list[LiveEvent]) -> None: ...
