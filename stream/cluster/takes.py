"""Where one partition of the frames stands, and which retained messages a monitor that takes it
over hands to its processors: pure book-keeping, no I/O.

A :class:`Checkpoint` says that every message before JetStream sequence ``next`` has been
processed and its events published, except for the takes still ``open`` then (stream -> its
instance and the sequence of its first skeleton message). A monitor that takes the partition over
consumes it from the earliest of those starts and :class:`PartitionLog` sorts what comes:

- a message of an open take, from its start on: handed over (the take is rebuilt: the processor
  is deterministic, so it reaches the same state and decides the same events; the events sink
  publishes only those not published before);
- any other message before ``next``: skipped (its take ended and was published before);
- every message from ``next`` on: handed over.

A skeleton message of a new instance opens that stream's take; its end message closes it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from replay.wire import EndMessage, SkeletonMessage

__all__ = ["Checkpoint", "PartitionLog"]


@dataclass(frozen=True)
class Checkpoint:
    """``next``: the first JetStream sequence not processed; ``open``: stream -> (instance, start
    sequence) of each take that had not ended by then."""

    next: int = 1
    open: dict[str, tuple[int, int]] = field(default_factory=dict)

    def to_bytes(self) -> bytes:
        return json.dumps({"next": self.next, "open": {s: list(v) for s, v in self.open.items()}}).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> Checkpoint:
        """The checkpoint a monitor stored; ValueError if these bytes are not one."""
        try:
            doc = json.loads(data)
            opened = {str(s): (int(v[0]), int(v[1])) for s, v in doc["open"].items()}
            return cls(int(doc["next"]), opened)
        except (ValueError, TypeError, KeyError, IndexError, AttributeError) as e:
            raise ValueError(f"not a partition checkpoint: {e}") from None


class PartitionLog:
    """One partition as its monitor consumes it, from ``checkpoint`` on (None: from the first
    message kept). :meth:`start` is where to consume from; :meth:`accept` says of each message
    whether the processors take it; :meth:`checkpoint` is where the partition stands once what was
    accepted has been processed."""

    def __init__(self, checkpoint: Checkpoint | None = None) -> None:
        cp = checkpoint or Checkpoint()
        self.replay_until = cp.next  # messages before it were processed before: only open takes' are rebuilt
        self.open: dict[str, tuple[int, int]] = dict(cp.open)
        self.next = cp.next
        self.streams: set[str] = set(cp.open)  # every stream handed over: released with the partition
        self.skipped = 0
        self.rebuilt = 0

    def start(self) -> int:
        """The first JetStream sequence to consume."""
        return min([self.next, *(start for _, start in self.open.values())])

    def accept(self, seq: int, stream: str, msg: object) -> bool:
        """Whether message ``msg`` (decoded, or the ProtocolError it was) of ``stream`` at JetStream
        sequence ``seq`` goes to the processors; the open takes follow it."""
        if seq < self.replay_until:  # consumed again after a takeover: only the open takes are rebuilt
            take = self.open.get(stream)
            if take is None or seq < take[1]:
                self.skipped += 1
                return False
            if isinstance(msg, EndMessage) and msg.instance == take[0]:
                del self.open[stream]
            self.rebuilt += 1
            self.streams.add(stream)
            return True
        if isinstance(msg, SkeletonMessage):
            take = self.open.get(stream)
            if take is None or take[0] != msg.instance:
                self.open[stream] = (msg.instance, seq)
        elif isinstance(msg, EndMessage) and self.open.get(stream, (None,))[0] == msg.instance:
            del self.open[stream]
        self.streams.add(stream)
        self.next = max(self.next, seq + 1)
        return True

    def checkpoint(self) -> Checkpoint:
        """Where the partition stands, once everything accepted so far has been processed."""
        return Checkpoint(self.next, dict(self.open))
