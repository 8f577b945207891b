"""Output adapters for keyframe events: each takes typed events and puts them on its wire.

An :class:`EventSink` publishes every batch of :class:`~stream.live.events.KeyframeEvent` the monitor
emits, in order. A new output (LSL markers, a recorder) is one new class here and one line in
:func:`stream.server.serve`. (The Rerun view is a sink of a richer kind: it sees every frame, see
:mod:`stream.view.viewer`.)
"""

from __future__ import annotations

import socket
from collections.abc import Sequence
from typing import Protocol

from replay import protocol
from replay.replayer import HWM
from stream.live.events import KeyframeEvent

__all__ = ["EventSink", "OscEventSender", "ZmqEventPublisher"]


class EventSink(Protocol):
    def publish(self, events: Sequence[KeyframeEvent]) -> None: ...

    def close(self) -> None: ...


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


class OscEventSender:
    """``/keyframe`` datagrams to ``(host, port)``, plain OSC types for Max, Pd or TouchDesigner."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def publish(self, events: Sequence[KeyframeEvent]) -> None:
        for e in events:
            self.socket.sendto(protocol.event_osc(e.to_json()), self.address)

    def close(self) -> None:
        self.socket.close()
