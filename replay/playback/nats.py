"""NATS JetStream for a replay and for the monitors: one connection on an asyncio loop of its own,
the two JetStream streams set up, and :class:`NatsSender`, the replay's transport.

nats-py (the NATS authors' asyncio client) is an optional dependency (``pip install
'keyframe-mocap[nats]'``); nothing here imports it until a link is made. The subjects, the
partition mapping and the message bytes are :mod:`replay.wire.nats`'s.
"""

from __future__ import annotations

import asyncio
import itertools
import random
import threading
import time
from collections.abc import Coroutine
from dataclasses import dataclass
from typing import Any

from replay.wire import nats as subjects
from replay.wire import zeromq

__all__ = [
    "DEFAULT_NATS",
    "DEFAULT_PARTITIONS",
    "EVENTS_MAX_AGE",
    "MAX_AGE",
    "MAX_BYTES",
    "NatsLink",
    "NatsSender",
    "Retention",
    "ensure_streams",
]

#: Where NATS listens by default (nats-server's own default port, on this machine).
DEFAULT_NATS = "nats://127.0.0.1:4222"
#: Partitions of the stream names, when the frames stream is made: room for 16 monitors.
DEFAULT_PARTITIONS = 16
#: How long the server remembers a message id, to drop the same message sent again (s).
DUPLICATE_WINDOW = 120.0


@dataclass(frozen=True)
class Retention:
    """What JetStream keeps of the frames: up to ``max_age`` seconds and ``max_bytes`` bytes (the
    oldest go first), and of the events up to ``events_max_age`` seconds; None: the default when the
    stream is made (:data:`MAX_AGE`, :data:`MAX_BYTES`, :data:`EVENTS_MAX_AGE`), and an existing
    stream's own limit left as it is. A monitor that takes a stream over rebuilds it from its take's
    first frame, so a take longer than what is kept is rebuilt from where the kept frames start
    (said and counted: docs/scale.md)."""

    max_age: float | None = None
    max_bytes: int | None = None
    events_max_age: float | None = None

    def __post_init__(self) -> None:
        for value in (self.max_age, self.max_bytes, self.events_max_age):
            if value is not None and not value > 0:
                raise ValueError("the retention's ages and bytes must be positive")


#: What the frames stream keeps when it is made without limits given: an hour, 8 GiB; the events a day.
MAX_AGE, MAX_BYTES, EVENTS_MAX_AGE = 3600.0, 8 << 30, 86400.0


class NatsLink:
    """One NATS connection on an asyncio loop in a daemon thread of its own. :meth:`call` runs a
    coroutine there from any thread and waits for it (bounded); :meth:`spawn` starts one. The
    client reconnects by itself for as long as the link is open (a server restart is waited out)."""

    def __init__(self, url: str, name: str, timeout: float = 5.0) -> None:
        import nats

        _reachable(url, timeout)
        self.url = url
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, name=f"nats-{name}", daemon=True)
        self._thread.start()
        self.disconnects = 0

        async def disconnected() -> None:
            self.disconnects += 1

        async def quiet(e: Exception) -> None:  # reconnection errors: the client retries; counted as disconnects
            pass

        options = dict(
            name=name,
            connect_timeout=timeout,
            allow_reconnect=True,
            max_reconnect_attempts=-1,
            reconnect_time_wait=0.2,
            disconnected_cb=disconnected,
            error_cb=quiet,
        )

        async def connect():  # the client retries a refused first connection too: bounded here
            return await asyncio.wait_for(nats.connect(url, **options), timeout)

        try:
            self.nc = self.call(connect(), timeout + 1.0)
        except BaseException as e:
            self._stop()
            why = f"nothing accepted a connection within {timeout:g} s" if isinstance(e, TimeoutError) else str(e)
            raise ConnectionError(f"no NATS server answers at {url} ({why})") from None
        self.js = self.nc.jetstream(timeout=timeout)

    def call(self, coro: Coroutine, timeout: float) -> Any:
        """Run ``coro`` on the link's loop; its result, or TimeoutError after ``timeout`` s."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def spawn(self, coro: Coroutine):
        """Start ``coro`` on the link's loop; a concurrent future of its result."""
        return asyncio.run_coroutine_threadsafe(coro, self.loop)

    def close(self, timeout: float = 2.0) -> None:
        """Close the connection (what it sent is flushed first) and stop its thread; bounded."""
        if not self._thread.is_alive():
            return
        try:
            self.call(self.nc.close(), timeout)
        except Exception:  # closing a connection that cannot flush: nothing more to do
            pass
        self._stop()

    def _stop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(2.0)
        if not self._thread.is_alive():
            self.loop.close()


def _reachable(url: str, timeout: float) -> None:
    """ConnectionError at once, with the reason, when nothing accepts a TCP connection at ``url``
    (the client would go on retrying a refused first connection until its timeout)."""
    import socket
    from urllib.parse import urlsplit

    where = urlsplit(url if "://" in url else f"nats://{url}")
    try:
        with socket.create_connection((where.hostname or "127.0.0.1", where.port or 4222), timeout):
            pass
    except OSError as e:
        raise ConnectionError(f"no NATS server answers at {url} ({e.strerror or e})") from None


async def ensure_streams(
    js, partitions: int | None = None, retention: Retention | None = None, frames: bool = True
) -> int | None:
    """The frames and events streams (the events stream alone unless ``frames``), made if missing
    (with ``partitions``, default :data:`DEFAULT_PARTITIONS`, and ``retention``, default
    :class:`Retention`'s), or their limits set to ``retention`` when given. Returns the frames
    stream's partition count (None without ``frames``); ValueError when ``partitions`` is not the
    one it has (it is fixed when the stream is made)."""
    from nats.js.errors import APIError, BadRequestError, NotFoundError

    try:
        return await _ensure(js, partitions, retention, frames)
    except (BadRequestError, NotFoundError):
        raise
    except APIError as e:  # the server refused the streams' settings: said as they are
        raise ValueError(f"JetStream refused the streams: {e.description}") from None


async def _ensure(js, partitions: int | None, retention: Retention | None, frames: bool) -> int | None:
    from nats.js.api import StorageType, StreamConfig, SubjectTransform
    from nats.js.errors import BadRequestError, NotFoundError

    limits = retention or Retention()
    age = limits.max_age or MAX_AGE
    events_age = limits.events_max_age or EVENTS_MAX_AGE
    source, destination = subjects.partition_transform(partitions or DEFAULT_PARTITIONS)
    wanted = {
        subjects.FRAMES_STREAM: StreamConfig(
            name=subjects.FRAMES_STREAM,
            subjects=[source],
            subject_transform=SubjectTransform(src=source, dest=destination),
            storage=StorageType.FILE,
            max_age=age,
            max_bytes=limits.max_bytes or MAX_BYTES,
            duplicate_window=min(DUPLICATE_WINDOW, age),  # the server wants it within the age
        ),
        subjects.EVENTS_STREAM: StreamConfig(
            name=subjects.EVENTS_STREAM,
            subjects=["kfm.events.>"],
            storage=StorageType.FILE,
            max_age=events_age,
            duplicate_window=min(DUPLICATE_WINDOW, events_age),
        ),
    }
    if not frames:
        del wanted[subjects.FRAMES_STREAM]
    have = None
    for name, config in wanted.items():
        try:
            info = await js.stream_info(name)
        except NotFoundError:
            try:
                info = await js.add_stream(config)
            except BadRequestError:  # another one made it meanwhile
                info = await js.stream_info(name)
        else:
            given = {"max_age": limits.max_age, "max_bytes": limits.max_bytes}
            if name == subjects.EVENTS_STREAM:
                given = {"max_age": limits.events_max_age}
            changed = {k: v for k, v in given.items() if v is not None and getattr(info.config, k) != v}
            if changed:  # the limits given, set on the stream there; the others left as they are
                for k, v in changed.items():
                    setattr(info.config, k, v)
                info.config.duplicate_window = min(DUPLICATE_WINDOW, info.config.max_age or DUPLICATE_WINDOW)
                info = await js.update_stream(info.config)
        if name == subjects.FRAMES_STREAM:
            transform = info.config.subject_transform
            have = subjects.partitions_of(transform.dest if transform else "")
            if have is None:
                raise ValueError(f"JetStream stream {name} exists but does not partition kfm.frames.*: not ours")
            if partitions is not None and partitions != have:
                raise ValueError(
                    f"the frames stream has {have} partitions, fixed when it was made; not {partitions} "
                    f"(leave --partitions out, or delete the stream {name} first)"
                )
    return have


class NatsSender:
    """A replay's transport over NATS JetStream (:class:`~replay.playback.pacing.Replayer`'s
    ``skeleton``, ``frame``, ``frames``, ``end``): each message goes to ``kfm.frames.<stream>`` and
    is stored before the stream's next one is sent (its ack awaited, a lost one sent again with the
    same message id until stored), so every stream's messages are kept in their order and once
    each, through a server restart too. Streams go out side by side; one sender serves replays on
    several threads. At most ``queue`` messages per stream wait (a sender ahead of the server
    waits for room: nothing is dropped)."""

    def __init__(
        self,
        url: str,
        partitions: int | None = None,
        retention: Retention | None = None,
        queue: int = 1024,
        link: NatsLink | None = None,
    ) -> None:
        self.link = link or NatsLink(url, "kfm-replay")
        self.endpoint = url
        try:
            self.partitions = self.link.call(ensure_streams(self.link.js, partitions, retention), 10.0)
        except BaseException:
            self.link.close()
            raise
        self._id = f"{random.SystemRandom().randrange(2**48):012x}"
        self._numbers = itertools.count()
        self._queue = queue
        self._streams: dict[str, tuple[asyncio.Queue, threading.Semaphore, Any]] = {}
        self._lock = threading.Lock()
        self.sent = 0
        self.retries = 0

    def wait_for_subscriber(self, timeout: float) -> bool:
        """Always True: JetStream keeps the messages for monitors that come later."""
        return True

    def skeleton(self, header: dict) -> None:
        self._send(header["stream"], zeromq.encode_skeleton(header))

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        self._send(stream, zeromq.encode_frame(stream, instance, seq, fps, skeleton_id, positions, rotations))

    def frames(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        self._send(stream, zeromq.encode_frames(stream, instance, seq, fps, skeleton_id, positions, rotations))

    def end(self, stream, instance, seq) -> None:
        self._send(stream, zeromq.encode_end(stream, instance, seq))

    def _send(self, stream: str, parts: list) -> None:
        with self._lock:
            lane = self._streams.get(stream)
            if lane is None:
                q: asyncio.Queue = asyncio.Queue()
                room = threading.Semaphore(self._queue)
                lane = self._streams[stream] = (q, room, self.link.spawn(self._pump(stream, q, room)))
            msg_id = f"{self._id}.{next(self._numbers)}"
        lane[1].acquire()
        self.link.loop.call_soon_threadsafe(lane[0].put_nowait, (msg_id, subjects.pack(parts)))

    async def _pump(self, stream: str, q: asyncio.Queue, room: threading.Semaphore) -> None:
        """One stream's messages, each stored before the next is sent."""
        subject = subjects.frames_subject(stream)
        while True:
            item = await q.get()
            if item is None:
                return
            msg_id, data = item
            while True:
                try:
                    await self.link.js.publish(subject, data, timeout=2.0, headers={"Nats-Msg-Id": msg_id})
                    break
                except Exception:  # no ack (a server restarting, a full stream): the same message again
                    self.retries += 1
                    await asyncio.sleep(0.1)
            self.sent += 1
            room.release()

    def close(self, linger: float | None = None) -> None:
        """Wait up to ``linger`` s (default 30) for every message to be stored, then close; what was
        not stored by then is said on stderr (with the count)."""
        import sys

        linger = 30.0 if linger is None else linger
        with self._lock:
            lanes = list(self._streams.values())
        for q, _, _ in lanes:
            self.link.loop.call_soon_threadsafe(q.put_nowait, None)
        deadline = time.monotonic() + linger
        left = 0
        for q, _, task in lanes:
            try:
                task.result(max(deadline - time.monotonic(), 0.0))
            except Exception:  # not stored in time: the rest of this stream's queue is lost
                task.cancel()
                left += max(q.qsize() - 1, 0)  # less the closing None
        if left:
            print(f"kfm replay: {left} messages were not stored by NATS within {linger:g} s: lost", file=sys.stderr)
        self.link.close()
