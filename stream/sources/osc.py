"""Mocap frames as OSC datagrams on a UDP port."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from replay.wire import ProtocolError, SkeletonAssembler, decode_osc, osc
from stream.live.ports import Item, Warn
from stream.sources.receive import bind_udp, count_left, take

__all__ = ["OscConfig", "OscDecoder", "OscSource"]


@dataclass
class OscDecoder:
    """Datagrams -> decoded items; a skeleton's parts are joined (:class:`~replay.wire.SkeletonAssembler`)
    and become one item when the last arrives."""

    assembler: SkeletonAssembler = field(default_factory=SkeletonAssembler)

    def __call__(self, batch: list[tuple[bytes, float]]) -> list[Item]:
        """``(datagram, arrival)`` pairs, in order."""
        out: list[Item] = []
        for dgram, arrival in batch:
            try:
                msg = decode_osc(dgram, self.assembler)
            except ProtocolError as e:
                out.append((e, arrival))
                continue
            if msg is not None:
                out.append((msg, arrival))
        return out


@dataclass(frozen=True)
class OscConfig:
    """The UDP port the OSC input binds (0: a free one) on ``host`` (0.0.0.0 for senders on a LAN)."""

    port: int
    host: str = "127.0.0.1"

    def open(self, context: Any = None, warn: Warn | None = None) -> OscSource:
        return OscSource(self.host, self.port)


class OscSource:
    """A UDP socket bound to ``host:port`` for OSC datagrams (a 4 MiB receive buffer: bursts are not lost)."""

    name = "osc_port"

    def __init__(self, host: str, port: int) -> None:
        self.socket = bind_udp(host, port)
        self.address = self.socket.getsockname()[1]
        self.decode = OscDecoder()

    def pollable(self) -> object:
        return self.socket

    def receive(self, limit: int) -> list[Item]:
        return self.decode(take(lambda: self.socket.recv(65535), BlockingIOError, limit))

    def tick(self, now: float) -> list[Item]:
        return []

    def leftover(self) -> int:
        return count_left(lambda: self.socket.recv(65535), BlockingIOError, osc.frames_in)

    def close(self) -> None:
        self.socket.close()
