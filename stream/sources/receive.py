"""Reading what waits on a non-blocking socket, each message stamped with its arrival time."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

__all__ = ["bind_udp", "count_left", "take"]

#: A UDP source's receive buffer: bursts are held, not lost (net.core.rmem_max caps what is granted).
UDP_BUFFER = 4 << 20


def bind_udp(host: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to ``host:port`` (port 0: a free one) with a 4 MiB receive
    buffer; closed again if binding fails."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_BUFFER)
        sock.bind((host, port))
    except Exception:
        sock.close()
        raise
    sock.setblocking(False)
    return sock


def take(
    receive: Callable[[], object], empty: type[BaseException] | tuple[type[BaseException], ...], limit: int
) -> list:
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


def count_left(
    receive: Callable[[], T],
    empty: type[BaseException] | tuple[type[BaseException], ...],
    frames_in: Callable[[T], int],
) -> int:
    """Read a non-blocking ``receive`` until ``empty``; how many frames the messages held."""
    frames = 0
    while True:
        try:
            message = receive()
        except empty:
            return frames
        frames += int(frames_in(message))
