"""Output adapters for keyframe events: each takes typed events and puts them on its wire.

An :class:`~stream.live.ports.EventSink` publishes every batch of
:class:`~stream.live.events.KeyframeEvent` the monitor emits, in order. A new output (LSL markers,
a recorder) is one new module here with its sink class and an ``open_sink(cfg, context)``, plus
one entry in :data:`OPENERS`. (The Rerun view is a sink of a richer kind, a
:class:`~stream.live.ports.ViewSink` that sees every frame: :mod:`stream.view`.)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from stream.live.ports import EventSink
from stream.sinks import lsl, osc, recorder, zeromq
from stream.sinks.osc import OscEventSender
from stream.sinks.zeromq import ZmqEventPublisher

__all__ = ["OPENERS", "EventSink", "OscEventSender", "ZmqEventPublisher"]

#: Every event output :func:`stream.server.serve` can open: ``open_sink(cfg, zmq_context) -> EventSink | None``.
OPENERS: tuple[Callable[[Any, Any], EventSink | None], ...] = (
    zeromq.open_sink,
    osc.open_sink,
    lsl.open_sink,
    recorder.open_sink,
)
