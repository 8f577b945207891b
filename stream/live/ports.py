"""The core's ports: what a source, an event sink, a frame tap and a view sink offer, as protocols,
and the config that opens each.

Adapters live outside the core (:mod:`stream.sources`, :mod:`stream.sinks`, :mod:`stream.view`)
and import only these shapes and the wire's messages, never the monitor: a source returns what
it decoded (:data:`Item` values), the loop hands them to :meth:`Monitor.handle
<stream.live.monitor.Monitor.handle>` and publishes the events it returns.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple, Protocol, TypeVar, runtime_checkable

from numpy.typing import NDArray

from replay.skeleton import Skeleton
from replay.wire import Message, ProtocolError, SkeletonMessage
from replay.wire.messages import Warn
from stream.live.events import LiveEvent

__all__ = ["AdapterConfig", "EventSink", "FrameTap", "Item", "Release", "Source", "TakeKeeper", "ViewSink", "Warn"]


class Release(NamedTuple):
    """Not a message on the wire: a source says these ``streams`` are no longer its own (another
    monitor runs them now, :mod:`stream.cluster`). The monitor forgets their processors without
    ending them: no last keys, their frames go on elsewhere."""

    streams: tuple[str, ...]


#: What a source hands the monitor: a decoded message, or the error that says why a message was
#: not one (or a :class:`Release`), with its arrival time (clock seconds: perf_counter, or the
#: sender's LSL time).
Item = tuple[Message | ProtocolError | Release, float]

A = TypeVar("A", covariant=True)


class AdapterConfig(Protocol[A]):
    """A source's or sink's settings, frozen: :meth:`open` makes the adapter (binding its sockets,
    opening its files) in the thread that will use it; ``warn`` is where it says what it notices."""

    def open(self, context: Any, warn: Warn) -> A:
        """The adapter, open; ``context`` is the loop's ``zmq.Context`` (used by ZeroMQ adapters only)."""
        ...


class Source(Protocol):
    """Bytes in: bound where its config said, and returns what is waiting, decoded, in one batch."""

    @property
    def name(self) -> str:
        """The key under which the loop reports where it bound (``zmq``, ``osc_port``, ...)."""
        ...

    @property
    def address(self) -> object:
        """Where it bound: an endpoint, a port."""
        ...

    def pollable(self) -> object:
        """What a ``zmq.Poller`` waits on: a ZeroMQ socket or a plain socket."""
        ...

    def receive(self, limit: int) -> list[Item]:
        """What is waiting (up to ``limit`` messages read), decoded, in arrival order; [] when idle."""
        ...

    def tick(self, now: float) -> list[Item]:
        """Called about ten times a second: time-based work, such as ending a stream whose
        sender fell silent (``now`` in perf_counter seconds). Most sources return []."""
        ...

    def leftover(self) -> int:
        """At shutdown, once the time to process is up: read what is still waiting without
        processing it, and say how many frames that was (so none is lost silently)."""
        ...

    def close(self) -> None:
        """Close its sockets; a second call does nothing."""
        ...


@runtime_checkable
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

    def close(self) -> None:
        """Close its sockets or files; a second call does nothing."""
        ...


@runtime_checkable
class TakeKeeper(Protocol):
    """An event sink that keeps something of each take it publishes (the NATS events sink: where
    each take's events stand, :class:`~stream.cluster.sink.EventPlaces`). Told when the monitor
    gives a stream up (a :class:`Release`), after the events decided before that, so that what
    it kept does not outlive the monitor's part in the take: if the stream comes back (rebuilt
    from its take's start), it starts afresh."""

    def released(self, stream: str) -> None: ...


@runtime_checkable
class FrameTap(Protocol):
    """What the monitor accepts, in its order (a recorder): each stream's skeleton message, its
    frames as they arrive, before processing (seq (n,), positions (n, J, 3) in file units, and the
    local rotations (n, J, 4) when its skeleton says its frames carry them), the
    events they made, and its end, after its last events. The monitor is given its taps when it
    is made; the loop closes them with the sinks."""

    @property
    def name(self) -> str:
        """The key under which the loop reports where it writes."""
        ...

    @property
    def address(self) -> object:
        """Where it writes: a folder."""
        ...

    def skeleton(self, msg: SkeletonMessage) -> None: ...

    def frames(self, stream: str, seq: NDArray, positions: NDArray, rotations: NDArray | None = None) -> None: ...

    def events(self, events: Sequence[LiveEvent]) -> None: ...

    def end(self, stream: str) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class ViewSink(Protocol):
    """Everything a viewer shows of each stream: its skeleton, every labelled frame and score,
    each refit, the processing latency and the events. Positions are (n, J, 3) in file units,
    ``y`` (n, pca_dims) PCA coordinates, times in ms. Opened from its config like the other sinks
    (:class:`stream.view.adapter.RerunConfig`), the monitor is given it as its ``view`` and the
    loop closes it with the sinks, within a bound."""

    def skeleton(self, stream: str, skeleton: Skeleton, fps: float, metres_per_unit: float) -> None: ...

    def frames(
        self, stream: str, seq: NDArray, positions: NDArray, y: NDArray, labels: NDArray, pca_dims: int
    ) -> None: ...

    def scores(self, stream: str, seq: NDArray, scores: NDArray) -> None: ...

    def refit(self, stream: str, seq: int, centres: NDArray) -> None: ...

    def timing(self, stream: str, seq: NDArray, latency_ms: NDArray, rate: float) -> None: ...

    def events(self, events: list[LiveEvent]) -> None: ...

    def close(self) -> None: ...
