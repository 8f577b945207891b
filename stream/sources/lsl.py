"""Mocap frames from Lab Streaming Layer: every stream of type ``MoCap`` (or those with a name).

A resolver finds the streams as they appear; each gets an inlet (clock-synchronised, so its
timestamps are on this machine's LSL clock, which on Linux is ``time.perf_counter``'s) and a
thread that pulls its samples and wakes the monitor's poller through a socket pair, so a frame is
handled when it arrives, not at the next tick. Per stream:

- the skeleton comes from the stream's ``desc`` (:func:`replay.wire.lsl.read_skeleton`), or, for a
  stream without one, from ``skeleton`` (a BVH or ASF/AMC file): its joints are matched to the
  channels by name (:func:`replay.wire.lsl.match_channels`; end sites the stream has no channels for
  are left out, positions in metres);
- a frame's time is its LSL timestamp, which is also its arrival for the latency the monitor
  counts and the keyframe events report;
- the stream name is the stream's, the instance comes from its LSL uid (a restarted outlet is a
  new instance); a stream silent for :data:`IDLE_END` seconds, or lost, has ended.

Problems (no skeleton and none given, channels that fit no skeleton, an irregular rate, samples
with NaN) are one line and a ``decode_errors`` count each; the monitor goes on.
"""

from __future__ import annotations

import queue
import socket
import threading
from dataclasses import dataclass
from typing import Any

from replay.skeleton import Skeleton
from replay.wire import ProtocolError, lsl
from stream.live.ports import Item, Warn

__all__ = ["IDLE_END", "LslConfig", "LslSource"]

#: Seconds of silence after which a stream has ended.
IDLE_END = 2.0
#: Samples taken at once, and seconds an inlet waits for one before looking at its stop flag.
CHUNK = 1024
PULL_WAIT = 0.1


class _Inlet:
    """One stream's inlet and the thread that pulls it."""

    def __init__(self, source: LslSource, info: Any) -> None:
        self.source, self.info = source, info
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name=f"kfm-lsl-{info.name()}", daemon=True)
        self.last = 0.0  # LSL time of its latest sample (0: none yet)
        self.ended = False

    def _decoder(self, inlet: Any) -> lsl.LslDecoder:
        full = inlet.info(timeout=5.0)
        src = self.source
        irregular = lsl.load_pylsl().IRREGULAR_RATE
        return lsl.LslDecoder(
            full.name(),
            full.channel_count(),
            full.nominal_srate(),
            full.desc(),
            full.uid(),
            src.skeleton,
            src.skeleton_scale,
            irregular,
        )

    def _run(self) -> None:
        from replay.wire.lsl import load_pylsl

        pylsl = load_pylsl()

        try:
            inlet = pylsl.StreamInlet(self.info, max_buflen=30, processing_flags=pylsl.proc_clocksync)
            decoder = self._decoder(inlet)
        except ProtocolError as e:
            self.source.put(("bad", e))
            return
        except Exception as e:  # liblsl's own errors (a stream that went away while it was opened)
            self.source.put(("bad", ProtocolError(f"LSL stream {self.info.name()!r}: {type(e).__name__}: {e}")))
            return
        name = decoder.skeleton.stream
        try:
            # the first clock offset takes a moment to measure: before the data flows, so that no
            # sample waits for it; then subscribe (a sender waiting for a consumer starts now)
            inlet.time_correction(timeout=5.0)
            inlet.open_stream(timeout=5.0)
        except Exception as e:
            self.source.put(("bad", ProtocolError(f"LSL stream {name!r}: {type(e).__name__}: {e}")))
            return
        self.source.put(("skeleton", decoder, pylsl.local_clock()))
        while not self.stop.is_set():
            try:
                # block for one sample (a chunk pull with a timeout waits for a full chunk), then take
                # whatever else is already waiting
                first, stamp = inlet.pull_sample(timeout=PULL_WAIT)
                if first is None:
                    continue
                more, later = inlet.pull_chunk(timeout=0.0, max_samples=CHUNK)
            except pylsl.LostError:
                break
            self.last = later[-1] if later else stamp
            self.source.put(("samples", decoder, [first, *more], [stamp, *later]))  # decoded in the loop's thread
        self.ended = True
        self.source.put(("end", decoder))


class LslSource:
    """Every LSL stream of type MoCap (named ``name``, if given), through inlets; ``skeleton`` the
    hierarchy for streams whose description has none (``skeleton_scale``: its metres per unit)."""

    name = "lsl"

    def __init__(
        self,
        stream_name: str | None = None,
        skeleton: Skeleton | None = None,
        skeleton_scale: float = 1.0,
        warn: Warn | None = None,
    ) -> None:
        from replay.wire.lsl import load_pylsl

        pylsl = load_pylsl()

        self.address = stream_name or f"every {lsl.MOCAP_TYPE} stream"
        self.warn = warn or (lambda line: None)
        self.skeleton, self.skeleton_scale = skeleton, skeleton_scale
        pred = f"type='{lsl.MOCAP_TYPE}'" + (f" and name='{stream_name}'" if stream_name else "")
        self.resolver = pylsl.ContinuousResolver(pred=pred)
        self._queue: queue.Queue = queue.Queue()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._inlets: dict[str, _Inlet] = {}
        self._next_look = 0.0

    def put(self, item: tuple) -> None:
        """From an inlet's thread: a result for the monitor, and a byte that wakes its poller."""
        self._queue.put(item)
        try:
            self._wake_w.send(b"x")
        except (BlockingIOError, OSError):
            pass  # the wake-up byte is a hint; the queue holds the data

    def pollable(self) -> object:
        return self._wake_r

    def receive(self, limit: int) -> list[Item]:
        try:
            while self._wake_r.recv(4096):
                pass
        except BlockingIOError:
            pass
        taken = 0
        out: list[Item] = []
        while taken < limit:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            taken += 1
            kind, *rest = item
            if kind == "bad":
                out.append((rest[0], 0.0))
            elif kind == "skeleton":
                out.append((rest[0].skeleton, rest[1]))
            elif kind == "samples":
                out += rest[0].feed(rest[1], rest[2])
            elif kind == "end" and (end := rest[0].end()) is not None:
                out.append((end, 0.0))
        return out

    def tick(self, now: float) -> list[Item]:
        if now >= self._next_look:  # new streams, every half second (the resolver works in the background)
            self._next_look = now + 0.5
            for info in self.resolver.results():
                uid = info.uid()
                if uid not in self._inlets:
                    inlet = self._inlets[uid] = _Inlet(self, info)
                    inlet.thread.start()
                    self.warn(
                        f"LSL: stream {info.name()!r}, {info.channel_count()} channels at "
                        f"{info.nominal_srate():g} Hz, from {info.hostname()}"
                    )
        for inlet in list(self._inlets.values()):
            if inlet.last and now - inlet.last >= IDLE_END and not inlet.stop.is_set():
                inlet.stop.set()  # its thread puts the end of the stream
        return []

    def leftover(self) -> int:
        frames = 0
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return frames
            frames += len(item[2]) if item[0] == "samples" else 0

    def close(self) -> None:
        for inlet in self._inlets.values():
            inlet.stop.set()
        for inlet in self._inlets.values():
            inlet.thread.join(1.0)
        self._wake_r.close()
        self._wake_w.close()


@dataclass(frozen=True)
class LslConfig:
    """The LSL MoCap streams to take: those named ``stream`` (None: every one); ``skeleton`` a
    motion file (BVH, ASF/AMC) whose skeleton streams without one in their description take."""

    stream: str | None = None
    skeleton: str | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> LslSource:
        skeleton, scale = None, 1.0
        if self.skeleton:
            from replay.formats.load import load_motion

            motion = load_motion(self.skeleton)
            skeleton, scale = motion.skeleton, motion.metres_per_unit
        return LslSource(self.stream, skeleton, scale, warn)
