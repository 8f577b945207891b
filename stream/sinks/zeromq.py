"""Keyframe events on a ZeroMQ PUB socket: topic ``keyframe.<stream>``, the event's JSON."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from replay import protocol
from replay.replayer import HWM
from stream.live.events import KeyframeEvent

if TYPE_CHECKING:
    from stream.server import ServerConfig

__all__ = ["ZmqEventPublisher", "open_sink"]


class ZmqEventPublisher:
    """A ZeroMQ PUB bound to ``endpoint``: ``keyframe.<stream>`` and the event's JSON."""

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

    def publish(self, events: Sequence[KeyframeEvent]) -> None:
        for e in events:
            self.socket.send_multipart(protocol.encode_event(e.to_json()))

    def close(self) -> None:
        self.socket.close()


def open_sink(cfg: ServerConfig, context: Any) -> ZmqEventPublisher | None:
    """The publisher ``cfg.events`` asks for, bound; None when it asks for none."""
    return ZmqEventPublisher(context, cfg.events) if cfg.events else None
