"""Mocap frames over ZeroMQ: a SUB socket that binds, so that many replays can connect."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from replay.wire import decode_zmq_many
from replay.wire.endpoints import DEFAULT_ZMQ, HWM
from replay.wire.zeromq import frames_in
from stream.live.ports import Item, Warn
from stream.sources.receive import count_left, take

__all__ = ["ZmqConfig", "ZmqSource", "decode_items"]


def decode_items(batch: list[tuple[list[bytes], float]]) -> list[Item]:
    """ZeroMQ messages as ``(parts, arrival)`` pairs -> decoded items, in order (one decode for a
    run of frames)."""
    decoded = decode_zmq_many([parts for parts, _ in batch])
    return [(msg, arrival) for msg, (_, arrival) in zip(decoded, batch)]


@dataclass(frozen=True)
class ZmqConfig:
    """Where the ZeroMQ input binds (``tcp://127.0.0.1:0``: a free port, said by the source's address)."""

    endpoint: str = DEFAULT_ZMQ

    def open(self, context: Any, warn: Warn | None = None) -> ZmqSource:
        return ZmqSource(context, self.endpoint)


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

    def receive(self, limit: int) -> list[Item]:
        receive = lambda: self.socket.recv_multipart(self._zmq.NOBLOCK, copy=True)  # noqa: E731
        return decode_items(take(receive, self._zmq.Again, limit))

    def tick(self, now: float) -> list[Item]:
        return []

    def leftover(self) -> int:
        return count_left(
            lambda: self.socket.recv_multipart(self._zmq.NOBLOCK, copy=False),
            self._zmq.Again,
            lambda parts: frames_in([p.buffer for p in parts]),
        )

    def close(self) -> None:
        self.socket.close()
