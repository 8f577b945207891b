"""Live events out to NATS JetStream, each once, whichever monitor decided it and how often.

Each event goes to ``kfm.events.<stream>.<kind>`` (:mod:`replay.wire.nats`), retained in the
``KFM_EVENTS`` stream, with its place in its take: ``at``, the frame whose arrival decided it
(``seq + latency_frames``, which never decreases along a take), and ``index``, its rank among the
events decided at that frame. The processor is deterministic, so a take rebuilt by another
monitor decides the same events at the same places. Before publishing a take's events the sink
reads the last event stored for its stream (again whenever the take starts over: a rebuild) and
publishes only what comes after it. What it kept of a stream's take is forgotten when the monitor
releases the stream: if the stream comes back, its take is rebuilt from its start and read afresh
(kept, a take whose rebuild began where the last run had stopped, at the same ``at``, would count
on from that run's index and publish its first events again). The message id
``<stream>.<instance>.<at>.<index>`` makes the server drop the same event sent twice within its
duplicate window (two monitors during a hand-over).

:class:`EventReader` is the other end: every event kept, or the new ones, as ``kfm listen --nats``
prints them.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from replay.playback.nats import DEFAULT_NATS, NatsLink, ensure_streams
from replay.wire import nats as subjects
from stream.live.events import LiveEvent, event_bytes
from stream.live.ports import Warn

__all__ = ["EventPlaces", "EventReader", "NatsEventSink", "NatsEventsConfig"]

#: How long one publication is retried (a server restarting) before its events are said lost.
PUBLISH_PATIENCE = 60.0


class EventPlaces:
    """Each event's place in its take, ``(at, index)``, and whether it is new: after the last one
    stored for its stream (``last(stream, instance)``: that place, or None). Pure."""

    def __init__(self) -> None:
        self._takes: dict[tuple[str, int], list] = {}  # (stream, instance) -> [stored place or None, at, index]

    def place(self, event: LiveEvent, last) -> tuple[tuple[int, int], bool]:
        """``(at, index)`` of ``event`` and whether it goes out; ``last(stream, instance)`` is asked
        when a take is first seen or starts over (its events' ``at`` went back)."""
        key = (event.stream, event.instance)
        at = int(event.seq) + int(event.latency_frames)
        take = self._takes.get(key)
        if take is None or at < take[1]:
            take = self._takes[key] = [last(event.stream, event.instance), at, 0]
        elif at == take[1]:
            take[2] += 1
        else:
            take[1], take[2] = at, 0
        where = (at, take[2])
        fresh = take[0] is None or where > take[0]
        if fresh:
            take[0] = where
        return where, fresh

    def forget(self, stream: str) -> None:
        """What was kept of ``stream``'s takes: gone (the monitor released it)."""
        for key in [k for k in self._takes if k[0] == stream]:
            del self._takes[key]


@dataclass(frozen=True)
class NatsEventsConfig:
    """Events to the JetStream events stream on NATS at ``url``."""

    url: str = DEFAULT_NATS

    def open(self, context: object, warn: Warn | None = None) -> NatsEventSink:
        return NatsEventSink(self.url, warn or (lambda line: None))


class NatsEventSink:
    """See the module. ``published`` events stored, ``suppressed`` not sent again (stored before),
    ``duplicates`` sent and dropped by the server (the same id), ``lost`` not stored in time."""

    name = "nats_events"

    def __init__(self, url: str, warn: Warn) -> None:
        self.address, self.warn = url, warn
        self.link = NatsLink(url, "kfm-monitor-events")
        try:
            self.link.call(ensure_streams(self.link.js, frames=False), 10.0)
        except BaseException:
            self.link.close()
            raise
        self.places = EventPlaces()
        self.published = self.suppressed = self.duplicates = self.lost = 0

    def publish(self, events: Sequence[LiveEvent]) -> None:
        lanes: dict[str, list] = {}
        for e in events:
            (at, index), fresh = self.places.place(e, self._last)
            if not fresh:
                self.suppressed += 1
                continue
            headers = {
                "Nats-Msg-Id": f"{e.stream}.{e.instance}.{at}.{index}",
                "Kfm-Instance": str(e.instance),
                "Kfm-At": str(at),
                "Kfm-Index": str(index),
            }
            body = event_bytes(e.to_json(lists=False))
            lanes.setdefault(e.stream, []).append((subjects.event_subject(e.stream, e.kind), body, headers))
        if lanes:
            try:
                self.link.call(self._publish(lanes), PUBLISH_PATIENCE + 5.0)
            except Exception as e:
                left = sum(len(v) for v in lanes.values())
                self.lost += left
                self.warn(f"nats: {left} events not stored ({type(e).__name__}: {e})")

    def released(self, stream: str) -> None:
        """The monitor gave ``stream`` up (its events so far published): if it comes back, its
        take is rebuilt from the start, and read afresh."""
        self.places.forget(stream)

    def _last(self, stream: str, instance: int) -> tuple[int, int] | None:
        """The place of the last event stored for ``stream``'s take ``instance`` (None: none)."""
        return self.link.call(self._last_stored(stream, instance), PUBLISH_PATIENCE)

    async def _last_stored(self, stream: str, instance: int) -> tuple[int, int] | None:
        from nats.js.errors import NotFoundError

        loop = asyncio.get_running_loop()
        deadline = loop.time() + PUBLISH_PATIENCE
        while True:
            try:
                msg = await self.link.js.get_last_msg(subjects.EVENTS_STREAM, f"kfm.events.{stream}.*")
            except NotFoundError:
                return None
            except Exception:
                if loop.time() > deadline:
                    raise
                await asyncio.sleep(0.2)
                continue
            h = msg.headers or {}
            if h.get("Kfm-Instance") != str(instance):
                return None
            return int(h["Kfm-At"]), int(h["Kfm-Index"])

    async def _publish(self, lanes: dict[str, list]) -> None:
        """Every stream's events in its order (each stored before the next is sent), the streams side by side."""
        await asyncio.gather(*(self._lane(items) for items in lanes.values()))

    async def _lane(self, items: list) -> None:
        loop = asyncio.get_running_loop()
        for subject, body, headers in items:
            deadline = loop.time() + PUBLISH_PATIENCE
            while True:
                try:
                    ack = await self.link.js.publish(subject, body, timeout=2.0, headers=headers)
                    break
                except Exception:
                    if loop.time() > deadline:
                        raise
                    await asyncio.sleep(0.1)
            if ack.duplicate:
                self.duplicates += 1
            else:
                self.published += 1

    def close(self) -> None:
        self.link.close()
        self.warn(
            f"nats: events published {self.published}, not sent again {self.suppressed}, dropped by the server as "
            f"duplicates {self.duplicates}, lost {self.lost}"
        )


class EventReader:
    """The events kept on NATS at ``url`` (``new``: only those published from now on), of every
    kind or only ``keyframe`` s (``final_only``), in the order they were stored."""

    def __init__(self, url: str, final_only: bool = False, new: bool = False) -> None:
        self.link = NatsLink(url, "kfm-listen")
        subject = "kfm.events.*.keyframe" if final_only else "kfm.events.>"
        try:
            self.link.call(ensure_streams(self.link.js, frames=False), 10.0)
            self._sub = self.link.call(self._subscribe(subject, new), 10.0)
        except BaseException:
            self.link.close()
            raise

    async def _subscribe(self, subject: str, new: bool):
        from nats.js.api import DeliverPolicy

        policy = DeliverPolicy.NEW if new else DeliverPolicy.ALL
        return await self.link.js.subscribe(
            subject, stream=subjects.EVENTS_STREAM, ordered_consumer=True, deliver_policy=policy
        )

    def receive(self, timeout: float) -> tuple[str, dict[str, Any] | None] | None:
        """The next event within ``timeout`` s as (subject, its JSON object or None); None if none came."""

        async def next_msg():
            try:
                return await self._sub.next_msg(timeout=max(timeout, 0.001))
            except asyncio.TimeoutError:
                return None

        msg = self.link.call(next_msg(), timeout + 5.0)
        if msg is None:
            return None
        try:
            doc = json.loads(msg.data)
        except ValueError:
            doc = None
        return msg.subject, (doc if isinstance(doc, dict) else None)

    def close(self) -> None:
        try:
            self.link.call(self._sub.unsubscribe(), 2.0)
        except Exception:  # the server gone: nothing to unsubscribe from
            pass
        self.link.close()
