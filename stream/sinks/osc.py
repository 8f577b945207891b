"""Keyframe events as OSC ``/keyframe`` datagrams, for Max, Pd or TouchDesigner."""

from __future__ import annotations

import socket
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from stream.live.events import KeyframeEvent

if TYPE_CHECKING:
    from stream.server import ServerConfig

__all__ = ["OscEventSender", "event_datagram", "open_sink"]


def event_datagram(event: dict[str, Any]) -> bytes:
    """``/keyframe`` with plain typed arguments: stream, frame, time, cluster, score (NaN: unknown)."""
    from pythonosc.osc_message_builder import OscMessageBuilder

    score = event.get("score")
    b = OscMessageBuilder("/keyframe")
    b.add_arg(event["stream"], "s")
    b.add_arg(int(event["seq"]), "i")
    b.add_arg(float(event["time"]), "f")
    b.add_arg(int(event["cluster"]), "i")
    b.add_arg(float("nan") if score is None else float(score), "f")
    return b.build().dgram


class OscEventSender:
    """``/keyframe`` datagrams to ``(host, port)``, plain OSC types for Max, Pd or TouchDesigner."""

    name = "events_osc"

    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def publish(self, events: Sequence[KeyframeEvent]) -> None:
        for e in events:
            self.socket.sendto(event_datagram(e.to_json()), self.address)

    def close(self) -> None:
        self.socket.close()


def open_sink(cfg: ServerConfig, context: Any) -> OscEventSender | None:
    """Datagrams to ``cfg.events_osc`` (host, port); None when it names none."""
    return OscEventSender(cfg.events_osc) if cfg.events_osc else None
