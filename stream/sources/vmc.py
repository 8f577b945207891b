"""Mocap frames from VMC senders (VirtualMotionCapture, VSeeFace, Waidayo, webcam trackers, ``kfm
replay --vmc``): a UDP socket whose datagrams :class:`replay.wire.vmc.VmcDecoder` (sans-IO: the
protocol, the skeleton, the rate, the senders' ends) turns into skeleton, frame and end messages.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from replay.wire import vmc
from replay.wire.vmc import VmcDecoder
from stream.live.ports import Item, Warn
from stream.sources.receive import bind_udp, count_left, take

__all__ = ["VmcConfig", "VmcSource"]


@dataclass(frozen=True)
class VmcConfig:
    """The UDP port the VMC input binds (0: a free one; VMC's own is 39539,
    :data:`replay.wire.vmc.DEFAULT_PORT`) on ``host``; ``stream`` names the first sender's
    stream (default ``vmc-HOST``), ``fps`` fixes the senders' rate (default: estimated)."""

    port: int = vmc.DEFAULT_PORT
    host: str = "127.0.0.1"
    stream: str | None = None
    fps: float | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> VmcSource:
        return VmcSource(self.host, self.port, self.stream, self.fps, warn)


class VmcSource:
    """A UDP socket bound to ``host:port`` for VMC senders (port 0: any free one); its notes (a
    sender's rate, a new skeleton) go to ``warn``."""

    name = "vmc_port"

    def __init__(
        self, host: str, port: int, stream: str | None = None, fps: float | None = None, warn: Warn | None = None
    ) -> None:
        self.socket = bind_udp(host, port)
        self.address = self.socket.getsockname()[1]
        self.decoder = VmcDecoder(stream, fps, warn)

    def pollable(self) -> object:
        return self.socket

    def receive(self, limit: int) -> list[Item]:
        out: list[Item] = []
        for (data, sender), arrival in take(lambda: self.socket.recvfrom(65535), BlockingIOError, limit):
            out += self.decoder.feed(data, sender, arrival)
        return out

    def tick(self, now: float) -> list[Item]:
        return list(self.decoder.tick(now))  # a list of Items (the decoder's are narrower)

    def leftover(self) -> int:
        # every datagram waiting is a frame (a bundle), and so is each frame held while a rate is estimated
        held = sum(len(s.frames) for s in self.decoder.senders.values())
        return held + count_left(lambda: self.socket.recvfrom(65535), BlockingIOError, lambda d: True)

    def close(self) -> None:
        self.socket.close()
