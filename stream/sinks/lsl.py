"""Keyframe events as a Lab Streaming Layer marker stream, lined up with the motion in an XDF recording.

An outlet of type ``Markers``, one string channel, irregular rate: each event's JSON, stamped with
the LSL time of its key frame (not the time the event was emitted): the frame's arrival, which
for an LSL source is the sample's own timestamp. LabRecorder then records the keys on the
motion's time line. Candidates and retractions, when they are on, go to a second marker outlet,
``<name>-candidates`` (opened with the first of them), so the key outlet holds final keys only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from stream.live.events import LiveEvent, event_text
from stream.live.ports import Warn

__all__ = ["LslMarkerSender", "LslMarkersConfig"]


@dataclass(frozen=True)
class LslMarkersConfig:
    """The marker outlet's name (its candidates go to ``NAME-candidates``)."""

    name: str

    def open(self, context: Any = None, warn: Warn | None = None) -> LslMarkerSender:
        return LslMarkerSender(self.name)


class LslMarkerSender:
    """A marker outlet named ``name`` (type ``Markers``, source id ``kfm-events-<name>``)."""

    name = "events_lsl"

    def __init__(self, outlet_name: str) -> None:
        self.outlet = _outlet(outlet_name)
        self.address = outlet_name
        self.candidates: Any = None  # the candidates' outlet, opened with the first candidate

    def publish(self, events: Sequence[LiveEvent]) -> None:
        now = time.perf_counter()  # the LSL clock (steady clock; perf_counter's on Linux)
        for e in events:
            # the key frame's arrival (an LSL source's sample time); an event read back from the wire
            # has none, and its latency counts back to it
            stamp = e.arrival if math.isfinite(e.arrival) else now - e.latency_ms / 1000.0
            if e.kind == "keyframe":
                self.outlet.push_sample([event_text(e.to_json(lists=False))], stamp)
                continue
            if self.candidates is None:
                self.candidates = _outlet(f"{self.address}-candidates")
            self.candidates.push_sample([event_text(e.to_json(lists=False))], stamp)

    def close(self) -> None:
        self.outlet = None  # the outlet goes with its last reference
        self.candidates = None


def _outlet(name: str):
    from replay.wire.lsl import load_pylsl

    pylsl = load_pylsl()

    info = pylsl.StreamInfo(name, "Markers", 1, pylsl.IRREGULAR_RATE, "string", f"kfm-events-{name}")
    info.desc().append_child("acquisition").append_child_value("manufacturer", "keyframe-mocap")
    return pylsl.StreamOutlet(info)
