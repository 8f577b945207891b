"""Put recorded motion on the wire as if it came from a stage.

:class:`Replayer` paces frames on an absolute schedule: frame ``n`` leaves at
``t0 + n / (fps x speed)``, so a slow send never accumulates into drift;
``speed=0`` sends as fast as the transport takes them. Frames that are due
together (an unpaced replay, or a paced one catching up after a stall) go out
as one batched message of up to ``batch`` frames; one frame due is one frame
message. The skeleton goes first and again at least once a second. A finished
(not looped) replay ends with an end-of-stream message. The transports are
:mod:`replay.playback.senders`.
"""

from __future__ import annotations

import random
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from replay.skeleton import Motion
from replay.wire.messages import MAX_BATCH, skeleton_header

__all__ = ["DEFAULT_BATCH", "ReplayStats", "Replayer", "terminal_progress"]

#: Frames in one batched message at most, by default: 64 frames of 31 joints are 24 KB.
DEFAULT_BATCH = 64


@dataclass
class ReplayStats:
    frames: int = 0
    skeletons: int = 0
    started: float = 0.0
    elapsed: float = 0.0
    max_lag: float = 0.0  # seconds a frame left after its scheduled time, at most

    @property
    def rate(self) -> float:
        return self.frames / self.elapsed if self.elapsed > 0 else 0.0


class Replayer:
    """Send ``motion`` through ``sender`` as stream ``stream``.

    ``speed`` scales time (0: unpaced); ``loop`` starts over at the end with
    the sequence numbers running on; ``frames`` caps how many frames go out
    (None: the file once, or forever with ``loop``); ``batch`` caps the frames sent in one
    message (1: every frame its own message, for receivers of protocol version 1); ``rotations``:
    the frames carry each joint's local rotation too (the skeleton message says so), for a
    transport that takes them (ZeroMQ).
    """

    def __init__(
        self,
        motion: Motion,
        sender,
        stream: str = "mocap",
        speed: float = 1.0,
        loop: bool = False,
        frames: int | None = None,
        instance: int | None = None,
        batch: int = DEFAULT_BATCH,
        rotations: bool = False,
    ) -> None:
        if not (speed >= 0 and np.isfinite(speed)):
            raise ValueError(f"speed must be 0 or positive, not {speed}")
        if not 1 <= batch <= MAX_BATCH:
            raise ValueError(f"batch must be 1 to {MAX_BATCH} frames, not {batch}")
        self.batch = int(batch)
        self.motion = motion
        self.sender = sender
        self.stream = stream
        self.speed = speed
        self.loop = loop
        self.limit = frames
        self.instance = instance if instance is not None else random.SystemRandom().randrange(1, 2**31)
        # with rotations: a joint with translation channels below the root moves off its rest offset,
        # which the header says
        fixed = not rotations or bool(
            np.allclose(motion.translations[:, 1:], motion.skeleton.offsets[1:], rtol=0, atol=1e-9)
        )
        self.header = skeleton_header(
            stream, self.instance, motion.skeleton, motion.fps, motion.unit, motion.metres_per_unit, rotations, fixed
        )
        self.positions = np.ascontiguousarray(motion.positions, dtype=np.float32)
        self.rotations = np.ascontiguousarray(motion.rotations, dtype=np.float32) if rotations else None
        self.stats = ReplayStats()

    def run(self, stop: threading.Event | None = None, progress=None) -> ReplayStats:
        """Send until done or ``stop`` is set; ``progress(stats, lag)`` is called about 5 times a second."""
        stop = stop or threading.Event()
        m, send = self.motion, self.sender
        total = None if self.loop else m.n_frames
        if self.limit is not None:
            total = self.limit if total is None else min(self.limit, total)
        period = 0.0 if self.speed == 0 else 1.0 / (m.fps * self.speed)
        s = self.stats
        s.started = time.perf_counter()
        send.skeleton(self.header)
        s.skeletons += 1
        last_skeleton = last_progress = s.started
        seq = 0
        sid = self.header["skeleton_id"]
        try:
            while (total is None or seq < total) and not stop.is_set():
                now = time.perf_counter()
                n = self.batch
                if period:
                    due = s.started + seq * period
                    if due > now:
                        time.sleep(due - now)
                        now = time.perf_counter()
                    lag = now - due
                    s.max_lag = max(s.max_lag, lag)
                    n = min(n, int(lag / period) + 1)  # every frame due by now
                else:
                    lag = 0.0
                if total is not None:
                    n = min(n, total - seq)
                if now - last_skeleton >= 1.0:  # re-sent at least once a second, for late subscribers
                    send.skeleton(self.header)
                    s.skeletons += 1
                    last_skeleton = now
                if n == 1:
                    i = seq % m.n_frames
                    q = None if self.rotations is None else self.rotations[i]
                    send.frame(self.stream, self.instance, seq, m.fps, sid, self.positions[i], q)
                else:
                    p, q = self._block(seq, n)
                    send.frames(self.stream, self.instance, seq, m.fps, sid, p, q)
                seq += n
                s.frames = seq
                if progress is not None and now - last_progress >= 0.2:
                    s.elapsed = now - s.started
                    progress(s, lag)
                    last_progress = now
        finally:
            s.elapsed = time.perf_counter() - s.started
            if seq:
                send.end(self.stream, self.instance, seq - 1)
        return s

    def _block(self, seq: int, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Frames seq .. seq + n - 1: positions (n, J, 3) and rotations (n, J, 4) or None, the
        motion's frames modulo its length."""
        i = seq % self.motion.n_frames
        index: slice | np.ndarray = slice(i, i + n)
        if i + n > self.motion.n_frames:
            index = (i + np.arange(n)) % self.motion.n_frames
        return self.positions[index], None if self.rotations is None else self.rotations[index]


def terminal_progress(stats: ReplayStats, lag: float) -> None:
    """One updating line on stderr: frames, rate, lag."""
    sys.stderr.write(f"\r{stats.frames:>9} frames  {stats.rate:>9,.0f} fr/s  lag {lag * 1000:6.2f} ms ")
    sys.stderr.flush()
