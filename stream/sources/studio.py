"""Bodies from Xsens MVN, Rokoko Studio Live and Axis Neuron: each a UDP port that the application
sends to, read by one socket adapter for the three (:class:`UdpBodySource`), which hands each
datagram to its protocol's sans-IO decoder (:mod:`replay.wire.studio`: :class:`MvnDecoder`,
:class:`RokokoDecoder`, :class:`NeuronDecoder`; what each makes of its system's streams is said
there). Each config's ``port`` defaults to its system's own, ``host`` to 127.0.0.1."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from replay.wire import mvn, neuron, rokoko
from replay.wire.bodies import BodyDecoder
from replay.wire.studio import MvnDecoder, NeuronDecoder, RokokoDecoder
from stream.live.ports import Item, Warn
from stream.sources.receive import bind_udp, count_left, take

__all__ = ["MvnConfig", "NeuronConfig", "RokokoConfig", "UdpBodySource"]


@dataclass(frozen=True)
class MvnConfig:
    """The UDP port MVN's network streamer sends to (its default 9763; 0: a free one) on ``host``."""

    port: int = mvn.DEFAULT_PORT
    host: str = "127.0.0.1"
    fps: float | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> UdpBodySource:
        return UdpBodySource("mvn", self.host, self.port, MvnDecoder(self.fps, warn))


@dataclass(frozen=True)
class RokokoConfig:
    """The UDP port Rokoko Studio's custom streaming sends to (its default 14043; 0: a free one)."""

    port: int = rokoko.DEFAULT_PORT
    host: str = "127.0.0.1"
    fps: float | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> UdpBodySource:
        return UdpBodySource("rokoko", self.host, self.port, RokokoDecoder(self.fps, warn))


@dataclass(frozen=True)
class NeuronConfig:
    """The UDP port Axis Neuron's BVH broadcast sends to (its default 7002; 0: a free one); ``skeleton``:
    a BVH exported from Axis for the actor's own hierarchy and offsets."""

    port: int = neuron.DEFAULT_PORT
    host: str = "127.0.0.1"
    fps: float | None = None
    skeleton: str | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> UdpBodySource:
        skeleton, unit = None, 0.01
        if self.skeleton:
            from replay import load_motion

            motion = load_motion(self.skeleton)
            skeleton, unit = motion.skeleton, motion.metres_per_unit
        return UdpBodySource("neuron", self.host, self.port, NeuronDecoder(self.fps, warn, skeleton, unit))


class UdpBodySource:
    """A UDP socket bound to ``host:port`` feeding one of the studio decoders."""

    def __init__(self, name: str, host: str, port: int, decoder: BodyDecoder) -> None:
        self.name = name
        self.socket = bind_udp(host, port)
        self.address = self.socket.getsockname()[1]
        self.decoder = decoder

    def pollable(self) -> object:
        return self.socket

    def receive(self, limit: int) -> list[Item]:
        received = take(lambda: self.socket.recvfrom(1 << 16), BlockingIOError, limit)
        return list(self.decoder.feed_many((data, sender, arrival) for (data, sender), arrival in received))

    def tick(self, now: float) -> list[Item]:
        return list(self.decoder.tick(now))  # a list of Items (the decoder's are narrower)

    def leftover(self) -> int:
        held = self.decoder.bodies.held()
        return held + count_left(lambda: self.socket.recv(1 << 16), BlockingIOError, self.decoder.frames_in)

    def close(self) -> None:
        self.socket.close()
