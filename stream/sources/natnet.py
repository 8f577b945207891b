"""Skeletons from OptiTrack Motive over NatNet (3.0 to 4.2): the socket of a NatNet client, whose
protocol state is the sans-IO :class:`~replay.wire.natnet_client.NatNetDecoder`.

:class:`NatNetSource` is the socket: one UDP socket that sends the requests to the server's
command port and receives the replies and, in unicast, the frames (Motive sends them where the
requests come from); with ``multicast`` it is bound to the data port (on every address: a socket
bound to one address does not see the group's datagrams) and joins the group on ``interface``, and
Motive's replies to its requests come to that port too.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass
from typing import Any

from replay.wire import natnet as nn
from replay.wire.natnet_client import NatNetDecoder
from stream.live.ports import Item, Warn
from stream.sources.receive import UDP_BUFFER, count_left, take

__all__ = ["NatNetConfig", "NatNetSource"]

#: What a read of the socket raises when nothing is waiting (or the server's port refused a request).
_EMPTY = (BlockingIOError, ConnectionRefusedError)


@dataclass(frozen=True)
class NatNetConfig:
    """Motive at ``server``, its command port ``command_port``; frames in unicast to a socket bound on
    ``host`` (port 0: a free one), or with ``multicast`` (a group such as Motive's 239.255.42.99) on
    that group's ``data_port``, joined on ``interface``; ``fps`` fixes the rate."""

    server: str = "127.0.0.1"
    command_port: int = nn.COMMAND_PORT
    host: str = "127.0.0.1"
    multicast: str | None = None
    data_port: int = nn.DATA_PORT
    interface: str = "0.0.0.0"
    fps: float | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> NatNetSource:
        return NatNetSource(self, warn)


class NatNetSource:
    """The UDP socket of a NatNet client (see the module docstring)."""

    name = "natnet"

    def __init__(self, config: NatNetConfig, warn: Warn | None = None) -> None:
        self.config = config
        self.server = (socket.gethostbyname(config.server), config.command_port)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_BUFFER)
            if config.multicast:
                self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # other clients on this machine
                # the group's frames and the replies to this socket's own requests (sent from this port)
                # both come to the data port: bound on every address, as multicast needs
                self.socket.bind(("", config.data_port))
                group = socket.inet_aton(config.multicast) + socket.inet_aton(config.interface)
                self.socket.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, group)
            else:
                self.socket.bind((config.host, 0))
        except Exception:
            self.socket.close()
            raise
        self.socket.setblocking(False)
        self.address = f"{config.server}:{config.command_port}"
        self.decoder = NatNetDecoder(config.fps, warn)
        self._send(0.0)

    def _send(self, now: float) -> None:
        for data in self.decoder.requests(now):
            try:
                self.socket.sendto(data, self.server)
            except OSError:  # no route yet, or the server's port refused (ICMP): asked again later
                pass

    def pollable(self) -> object:
        return self.socket

    def receive(self, limit: int) -> list[Item]:
        received = take(lambda: self.socket.recvfrom(1 << 16), _EMPTY, limit)
        out: list[Item] = list(self.decoder.feed_many((data, self.server, arrival) for (data, _), arrival in received))
        self._send(time.perf_counter())  # the descriptions asked for as soon as the server has answered
        return out

    def tick(self, now: float) -> list[Item]:
        self._send(now)
        return list(self.decoder.tick(now))  # a list of Items (the decoder's are narrower)

    def leftover(self) -> int:
        return self.decoder.bodies.held() + count_left(
            lambda: self.socket.recv(1 << 16), _EMPTY, self.decoder.frames_in
        )

    def close(self) -> None:
        self.socket.close()
