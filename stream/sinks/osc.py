"""Live events as OSC datagrams, for Max, Pd or TouchDesigner: ``/keyframe`` for a committed
keyframe (as before candidates), ``/candidate`` for a candidate, ``/candidate/confirm`` after
the ``/keyframe`` that confirms one, ``/candidate/retract`` for a withdrawn one."""

from __future__ import annotations

import socket
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from replay.wire import osc
from stream.live.events import LiveEvent, event_kind
from stream.live.ports import Warn

__all__ = ["OscEventSender", "OscEventsConfig", "event_datagram", "event_datagrams"]


def _score(event: dict[str, Any]) -> float:
    score = event.get("score")
    return float("nan") if score is None else float(score)


def event_datagram(event: dict[str, Any]) -> bytes:
    """``/keyframe`` with plain typed arguments: stream, frame, time, cluster, score (NaN: unknown)."""
    args = [("s", event["stream"]), ("i", int(event["seq"])), ("f", float(event["time"]))]
    return osc.message("/keyframe", [*args, ("i", int(event["cluster"])), ("f", _score(event))])


def event_datagrams(event: dict[str, Any]) -> list[bytes]:
    """The datagrams of a live event's wire object: a keyframe's ``/keyframe`` (and, when it
    confirms a candidate, ``/candidate/confirm``: stream, candidate id, frame, frames moved);
    ``/candidate`` (stream, id, frame, time, cluster, score: NaN if unknown); ``/candidate/retract``
    (stream, id, frame)."""
    kind = event_kind(event)
    if kind == "keyframe":
        out = [event_datagram(event)]
        if event.get("candidate") is not None:
            args = [("s", event["stream"]), ("i", int(event["candidate"])), ("i", int(event["seq"]))]
            out.append(osc.message("/candidate/confirm", [*args, ("i", int(event["moved"]))]))
        return out
    args = [("s", event["stream"]), ("i", int(event["id"])), ("i", int(event["seq"]))]
    if kind == "retract":
        return [osc.message("/candidate/retract", args)]
    more = [("f", float(event["time"])), ("i", int(event["cluster"])), ("f", _score(event))]
    return [osc.message("/candidate", [*args, *more])]


@dataclass(frozen=True)
class OscEventsConfig:
    """Where the events' datagrams go: ``host:port``."""

    port: int
    host: str = "127.0.0.1"

    def open(self, context: Any = None, warn: Warn | None = None) -> OscEventSender:
        return OscEventSender((self.host, self.port))


class OscEventSender:
    """The datagrams of :func:`event_datagrams` to ``(host, port)``, plain OSC types for Max, Pd or
    TouchDesigner."""

    name = "events_osc"

    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def publish(self, events: Sequence[LiveEvent]) -> None:
        for e in events:
            for dgram in event_datagrams(e.to_json()):
                self.socket.sendto(dgram, self.address)

    def close(self) -> None:
        self.socket.close()
