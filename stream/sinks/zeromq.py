"""Live events on a ZeroMQ PUB socket: topic ``keyframe.<stream>`` for a committed keyframe,
``candidate.<stream>`` for a candidate or its retraction (a ``type`` key says which); the
event's JSON. A subscriber to ``keyframe.`` gets the committed keys only, as before candidates."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from replay.wire.endpoints import DEFAULT_EVENTS, HWM
from stream.live.events import LiveEvent, event_bytes, event_topic
from stream.live.ports import Warn

__all__ = ["EventSubscriber", "ZmqEventPublisher", "ZmqEventsConfig", "event_parts"]


def event_parts(event: dict[str, Any]) -> list[bytes]:
    """The ZeroMQ parts of a live event's wire object (``to_json()``): topic ``keyframe.<stream>``
    (a keyframe) or ``candidate.<stream>`` (an object with a ``type``: a candidate or a retraction),
    and the object as compact JSON."""
    return [event_topic(event).encode(), event_bytes(event)]


@dataclass(frozen=True)
class ZmqEventsConfig:
    """Where the events' PUB binds (``kfm monitor``'s default, :data:`~replay.wire.endpoints.DEFAULT_EVENTS`;
    ``tcp://127.0.0.1:0``: a free port)."""

    endpoint: str = DEFAULT_EVENTS

    def open(self, context: Any, warn: Warn | None = None) -> ZmqEventPublisher:
        return ZmqEventPublisher(context, self.endpoint)


class ZmqEventPublisher:
    """A ZeroMQ PUB bound to ``endpoint``: each event's topic and JSON (:func:`event_parts`)."""

    name = "events"

    def __init__(self, context, endpoint: str) -> None:
        import zmq

        self.socket = context.socket(zmq.PUB)
        self.socket.setsockopt(zmq.SNDHWM, HWM)
        self.socket.setsockopt(zmq.LINGER, 1000)
        try:
            self.socket.bind(endpoint)
        except Exception:
            self.socket.close()
            raise
        self.address = self.socket.getsockopt(zmq.LAST_ENDPOINT).decode()
        self._more = zmq.SNDMORE

    def publish(self, events: Sequence[LiveEvent]) -> None:
        # each message's two parts sent by two calls (the first with SNDMORE): send_multipart's own
        # checks took 1.7 us a message, the two calls 0.7
        send, more = self.socket.send, self._more
        for e in events:
            topic, body = event_parts(e.to_json(lists=False))
            send(topic, more)
            send(body)

    def close(self) -> None:
        self.socket.close()


class EventSubscriber:
    """The other end of a :class:`ZmqEventPublisher`: a SUB connected to ``endpoint`` and
    subscribed to topics starting with ``topic`` (``keyframe.walk`` for one stream's committed
    keys; a sequence of prefixes for several, such as ``("keyframe.", "candidate.")``)."""

    def __init__(self, endpoint: str, topic: str | Sequence[str] = "keyframe.", context: Any = None) -> None:
        import zmq

        self.socket = (context or zmq.Context.instance()).socket(zmq.SUB)
        self.socket.setsockopt(zmq.LINGER, 0)
        for prefix in [topic] if isinstance(topic, str) else topic:
            self.socket.setsockopt(zmq.SUBSCRIBE, prefix.encode())
        try:
            self.socket.connect(endpoint)
        except Exception:
            self.socket.close()
            raise

    def receive(self, timeout: float) -> tuple[bytes, dict[str, Any] | None] | None:
        """The next message within ``timeout`` s, as (topic, its JSON object, or None when it
        holds none); None when nothing came."""
        if not self.socket.poll(max(int(timeout * 1000), 0)):
            return None
        parts = self.socket.recv_multipart()
        try:
            doc = json.loads(parts[1]) if len(parts) > 1 else None
        except ValueError:
            doc = None
        return parts[0], (doc if isinstance(doc, dict) else None)

    def close(self) -> None:
        self.socket.close()
