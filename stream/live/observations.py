"""What the core produced besides its events, as values: :meth:`Monitor.handle
<stream.live.monitor.Monitor.handle>` returns an :class:`Output`, and the loop hands each adapter
the observations its role takes (:class:`stream.roles.Roles`).

The core calls no adapter: a recorder (a frame tap) takes :class:`Accepted`, :class:`Arrived`,
:class:`Emitted` and :class:`Ended`; a viewer takes :class:`Accepted`, :class:`Labelled`,
:class:`Scored`, :class:`Refitted`, :class:`Timed` and :class:`Emitted`; the user's terminal takes
:class:`Problem`. They come in the order they happened: a stream's skeleton before its frames, its
last events before its end. Arrays are the core's own (not copied): read them, do not write them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from numpy.typing import NDArray

from replay.wire import SkeletonMessage
from stream.live.events import LiveEvent

__all__ = [
    "Accepted",
    "Arrived",
    "Emitted",
    "Ended",
    "Labelled",
    "Observation",
    "Output",
    "Problem",
    "Refitted",
    "Scored",
    "Timed",
]


@dataclass(frozen=True, slots=True)
class Accepted:
    """A stream's skeleton was taken: a new stream, or a new replay or skeleton of one."""

    msg: SkeletonMessage


@dataclass(frozen=True, slots=True)
class Arrived:
    """A stream's frames, accepted, before processing: seq (n,), positions (n, J, 3) in file units,
    local rotations (n, J, 4) or None."""

    stream: str
    seq: NDArray
    positions: NDArray
    rotations: NDArray | None


@dataclass(frozen=True, slots=True)
class Labelled:
    """Frames labelled by the model: seq (n,), positions (n, J, 3), ``y`` (n, pca_dims) PCA
    coordinates, labels (n,) cluster ids. Made only by a processor that is watched."""

    stream: str
    seq: NDArray
    positions: NDArray
    y: NDArray
    labels: NDArray
    pca_dims: int


@dataclass(frozen=True, slots=True)
class Scored:
    """The thesis' cosine scores (n,) of frames seq (n,), known once the frame after each came."""

    stream: str
    seq: NDArray
    scores: NDArray


@dataclass(frozen=True, slots=True)
class Refitted:
    """A refit's model took effect after frame ``seq``: its K-means centres (k, pca_dims)."""

    stream: str
    seq: int
    centres: NDArray


@dataclass(frozen=True, slots=True)
class Timed:
    """A batch was processed: its frames' processing latency (n,) in ms, and the stream's frames per
    second over its last half second of batches (nan until it has one: see ``_Stream.rate`` in
    :mod:`stream.live.monitor`)."""

    stream: str
    seq: NDArray
    latency_ms: NDArray
    rate: float


@dataclass(frozen=True, slots=True)
class Emitted:
    """Live events, in the order they were decided (:attr:`Output.events` gathers them)."""

    events: list[LiveEvent]


@dataclass(frozen=True, slots=True)
class Ended:
    """A stream ended (its sender said so, the monitor stopped, or another monitor took it:
    ``released``, after a :class:`~stream.live.ports.Release`)."""

    stream: str
    released: bool = False


@dataclass(frozen=True, slots=True)
class Problem:
    """One line the user should read (rate-limited by the monitor), without a newline."""

    line: str


Observation = Accepted | Arrived | Labelled | Scored | Refitted | Timed | Emitted | Ended | Problem


@dataclass(slots=True)
class Output:
    """What one call into the monitor produced: every observation in order (what the taps, the view
    and the terminal take), and from them the live events (what the event sinks publish)."""

    observations: list[Observation] = field(default_factory=list)

    @property
    def events(self) -> list[LiveEvent]:
        """The events of its :class:`Emitted` observations, in order."""
        return [e for o in self.observations if isinstance(o, Emitted) for e in o.events]

    @property
    def problems(self) -> list[str]:
        """The lines of its :class:`Problem` observations."""
        return [o.line for o in self.observations if isinstance(o, Problem)]
