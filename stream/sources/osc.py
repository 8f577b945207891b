"""Mocap frames as OSC datagrams on a UDP port."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from stream.live.monitor import Monitor
from stream.sources.receive import bind_udp, count_left, take

if TYPE_CHECKING:
    from stream.server import ServerConfig

__all__ = ["OscSource", "open_source"]


class OscSource:
    """A UDP socket bound to ``host:port`` for OSC datagrams (a 4 MiB receive buffer: bursts are not lost)."""

    name = "osc_port"

    def __init__(self, host: str, port: int) -> None:
        self.socket = bind_udp(host, port)
        self.address = self.socket.getsockname()[1]

    def pollable(self) -> object:
        return self.socket

    def drain(self, monitor: Monitor, limit: int) -> int:
        batch = take(lambda: self.socket.recv(65535), BlockingIOError, limit)
        monitor.handle_osc(batch)
        return len(batch)

    def tick(self, monitor: Monitor, now: float) -> None:
        pass

    def leftover(self) -> int:
        return count_left(lambda: self.socket.recv(65535), BlockingIOError, lambda d: d.startswith(b"/mocap/frame"))

    def close(self) -> None:
        self.socket.close()


def open_source(cfg: ServerConfig, context: Any) -> OscSource | None:
    """The UDP port ``cfg`` asks for (``cfg.osc_port`` on ``cfg.osc_host``); None when none."""
    return OscSource(cfg.osc_host, cfg.osc_port) if cfg.osc_port is not None else None
