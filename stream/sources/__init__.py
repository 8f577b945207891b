"""Input adapters of the monitor: sockets whose waiting messages drain into the sans-IO core.

A :class:`Source` binds where it is told, says where it bound, gives the poller something to wait on,
and on :meth:`~Source.drain` reads what is waiting (at most ``limit`` messages, each stamped with its
arrival time) and hands it to the :class:`~stream.live.monitor.Monitor` in one batch. A new input (VMC,
LSL) is one new class here and one line in :func:`stream.server.serve`.
"""

from __future__ import annotations

import socket
import time
from typing import Protocol

from replay.replayer import HWM
from stream.live.monitor import Monitor

__all__ = ["OscSource", "Source", "ZmqSource"]


class Source(Protocol):
    name: str  # the key under which serve()'s ready() reports where it bound
    address: object  # where it bound: an endpoint, a port

    def pollable(self) -> object:
        """What a ``zmq.Poller`` waits on: a ZeroMQ socket or a plain socket."""
        ...

    def drain(self, monitor: Monitor, limit: int) -> int:
        """Hand what is waiting (up to ``limit`` messages) to ``monitor``; how many there were."""
        ...

    def close(self) -> None: ...


def _take(receive, empty: type[BaseException], limit: int) -> list:
    """Up to ``limit`` ``(message, arrival)`` pairs from a non-blocking ``receive`` that raises ``empty``
    when nothing more is waiting."""
    batch: list = []
    while len(batch) < limit:
        try:
            message = receive()
        except empty:
            break
        batch.append((message, time.perf_counter()))
    return batch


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
        batch = _take(lambda: self.socket.recv_multipart(self._zmq.NOBLOCK, copy=True), self._zmq.Again, limit)
        monitor.handle_zmq(batch)
        return len(batch)

    def close(self) -> None:
        self.socket.close()


class OscSource:
    """A UDP socket bound to ``host:port`` for OSC datagrams (a 4 MiB receive buffer: bursts are not lost)."""

    name = "osc_port"

    def __init__(self, host: str, port: int) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            self.socket.bind((host, port))
        except Exception:
            self.socket.close()
            raise
        self.socket.setblocking(False)
        self.address = self.socket.getsockname()[1]

    def pollable(self) -> object:
        return self.socket

    def drain(self, monitor: Monitor, limit: int) -> int:
        batch = _take(lambda: self.socket.recv(65535), BlockingIOError, limit)
        monitor.handle_osc(batch)
        return len(batch)

    def close(self) -> None:
        self.socket.close()
