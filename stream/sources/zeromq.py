"""Mocap frames over ZeroMQ: a SUB socket that binds, so that many replays can connect."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from replay.wire.endpoints import HWM
from stream.live.monitor import Monitor
from stream.sources.receive import count_left, take

if TYPE_CHECKING:
    from stream.server import ServerConfig

__all__ = ["ZmqSource", "open_source"]


class ZmqSource:
    """A ZeroMQ SUB that binds ``endpoint`` (replays connect to it; many can), subscribed to ``mocap.``."""

    name = "zmq"

    def __init__(self, context, endpoint: str) -> None:
        import zmq

        self._zmq = zmq
        self.socket = context.socket(zmq.SUB)
        self.socket.setsockopt(zmq.RCVHWM, HWM)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.SUBSCRIBE, b"mocap.")
        try:
            self.socket.bind(endpoint)
        except Exception:
            self.socket.close()
            raise
        self.address = self.socket.getsockopt(zmq.LAST_ENDPOINT).decode()

    def pollable(self) -> object:
        return self.socket

    def drain(self, monitor: Monitor, limit: int) -> int:
        batch = take(lambda: self.socket.recv_multipart(self._zmq.NOBLOCK, copy=True), self._zmq.Again, limit)
        monitor.handle_zmq(batch)
        return len(batch)

    def tick(self, monitor: Monitor, now: float) -> None:
        pass

    def leftover(self) -> int:
        return count_left(
            lambda: self.socket.recv_multipart(self._zmq.NOBLOCK, copy=False),
            self._zmq.Again,
            lambda parts: bytes(parts[0].buffer[:12]) == b"mocap.frame.",
        )

    def close(self) -> None:
        self.socket.close()


def open_source(cfg: ServerConfig, context: Any) -> ZmqSource | None:
    """The source ``cfg`` asks for (``cfg.zmq``), bound; None when it asks for none."""
    return ZmqSource(context, cfg.zmq) if cfg.zmq else None
