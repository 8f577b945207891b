"""Output adapters for live events: each takes typed events and puts them on its wire.

Each output is a frozen config beside its sink (:class:`ZmqEventsConfig`, :class:`OscEventsConfig`,
:class:`LslMarkersConfig`, :class:`TcpEventsConfig`, :class:`RecorderConfig`) whose ``open(context,
warn)`` returns an :class:`~stream.live.ports.EventSink`, which publishes every batch of events the
loop hands it, in order. A sink that is a :class:`~stream.live.ports.FrameTap` (the recorder, the
NDJSON-over-TCP events, which send each stream's skeleton too) is given to the monitor as one. (The
Rerun view is a sink of a richer kind, a :class:`~stream.live.ports.ViewSink` that sees every frame:
:mod:`stream.view`.) A new output is one new module here.
"""

from __future__ import annotations

from stream.live.ports import EventSink
from stream.sinks.lsl import LslMarkersConfig, LslMarkerSender
from stream.sinks.osc import OscEventsConfig, OscEventSender
from stream.sinks.recorder import Recorder, RecorderConfig
from stream.sinks.tcp import TcpEvents, TcpEventsConfig
from stream.sinks.zeromq import ZmqEventPublisher, ZmqEventsConfig

__all__ = [
    "EventSink",
    "LslMarkerSender",
    "LslMarkersConfig",
    "OscEventSender",
    "OscEventsConfig",
    "Recorder",
    "RecorderConfig",
    "TcpEvents",
    "TcpEventsConfig",
    "ZmqEventPublisher",
    "ZmqEventsConfig",
]
