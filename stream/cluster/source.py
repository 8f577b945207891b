"""The monitor's NATS input: the partitions it holds a lease on, their retained frames, and the
hand-over of partitions between monitors.

In the link's asyncio thread, every ``lease / 3`` seconds a round:

- says the monitor is alive (a key in the ``kfm-monitors`` bucket, which forgets a key ``lease``
  seconds after its last write) and reads who else is;
- renews its lease on each partition it runs (a key in ``kfm-leases``, same time to live) and
  writes where each stands (:class:`~stream.cluster.takes.Checkpoint`, in ``kfm-checkpoints``);
- hands over the partitions another monitor now wins (:mod:`stream.cluster.assign`: a monitor
  joined) and takes those it wins whose lease is free (created: one winner), consuming each from
  its checkpoint's earliest open take.

A monitor killed holds its leases until they time out; the others then win its partitions and
take them over. The loop thread reads what was fetched (:meth:`NatsSource.receive`), sorted by
each partition's :class:`~stream.cluster.takes.PartitionLog`; before a partition is given up, its
streams are released from the monitor (a :class:`~stream.live.ports.Release` item), not ended.
"""

from __future__ import annotations

import asyncio
import os
import random
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from replay.playback.nats import DEFAULT_NATS, NatsLink, Retention, ensure_streams
from replay.wire import ProtocolError, decode_zmq
from replay.wire import nats as subjects
from stream.cluster.assign import wanted
from stream.cluster.takes import Checkpoint, PartitionLog
from stream.live.ports import Item, Release, Warn

__all__ = ["NatsConfig", "NatsSource"]

MONITORS, LEASES, CHECKPOINTS = "kfm-monitors", "kfm-leases", "kfm-checkpoints"
_HIGH = 16_384  # fetched messages waiting for the loop before fetching pauses (bounded memory)


@dataclass(frozen=True)
class NatsConfig:
    """A monitor among others on NATS at ``url``: it runs the partitions it wins, ``lease`` seconds
    the time a dead monitor's partitions wait (made with the buckets: the first monitor's value
    holds); ``partitions`` and ``retention`` are for making the frames stream (see
    :func:`~replay.playback.nats.ensure_streams`); ``name`` the monitor's (default host-pid-random)."""

    url: str = DEFAULT_NATS
    partitions: int | None = None
    lease: float = 3.0
    retention: Retention | None = None
    name: str | None = None

    def open(self, context: object, warn: Warn | None = None) -> NatsSource:
        return NatsSource(self, warn or (lambda line: None))


@dataclass(eq=False)
class _Partition:
    p: int
    log: PartitionLog
    lease: int  # the lease key's revision
    saved: int | None  # the checkpoint key's revision (None: none yet)
    snapshot: Checkpoint | None = None  # set by the loop thread once what it accepted is processed
    written: Checkpoint | None = None
    leaving: bool = False
    release_sent: bool = False
    released: asyncio.Event = field(default_factory=asyncio.Event)
    gone: asyncio.Event = field(default_factory=asyncio.Event)  # its consumer stops
    taken: float = 0.0  # when it was taken over (perf_counter s); 0 once its rebuild is done, or none
    task: asyncio.Future | None = None


class NatsSource:
    """See the module. ``address`` is the server's URL; ``held`` the partitions it runs now."""

    name = "nats"

    def __init__(self, config: NatsConfig, warn: Warn) -> None:
        self.config, self.warn = config, warn
        self.address = config.url
        self.id = config.name or f"{socket.gethostname()}-{os.getpid()}-{random.SystemRandom().randrange(16**4):04x}"
        self.link = NatsLink(config.url, f"kfm-monitor-{self.id}")
        self._lock = threading.Lock()
        self._raw: deque = deque()
        self._held: dict[int, _Partition] = {}
        self._released_now: list[_Partition] = []  # Release items returned, to confirm at the next call
        self._rx, self._tx = socket.socketpair()
        self._rx.setblocking(False)
        self._closing = False
        self._poke = asyncio.Event()  # set from the loop thread (through the link's loop): a round now
        self.truncated = 0  # takes rebuilt from after their start: their first frames were no longer kept
        self.takeovers = 0
        self.rebuilt = 0  # messages handed to the processors again: the open takes of partitions taken over
        self._maintainer: Any = None  # started by the loop's first turn (a monitor still starting holds no lease)
        try:
            self.partitions = self.link.call(ensure_streams(self.link.js, config.partitions, config.retention), 10.0)
            self.lease = self.link.call(self._buckets(), 10.0)
        except BaseException:
            self.close()
            raise

    # -- the loop thread ------------------------------------------------------------------------------

    def pollable(self) -> object:
        return self._rx

    def receive(self, limit: int) -> list[Item]:
        if self._maintainer is None:  # the loop runs: from now on it answers releases in time
            self._maintainer = self.link.spawn(self._maintain())
        try:
            while self._rx.recv(4096):
                pass
        except BlockingIOError:
            pass
        with self._lock:
            leaving = [part for part in self._held.values() if part.leaving and not part.release_sent]
            raws = [self._raw.popleft() for _ in range(min(limit, len(self._raw)))]
            more = bool(self._raw)
        if more:
            self._tx.send(b"x")
        now = time.perf_counter()
        items: list[Item] = []
        for part in leaving:
            part.release_sent = True
            items.append((Release(tuple(sorted(part.log.streams))), now))
            self._released_now.append(part)
        for part, seq, subject, data in raws:
            if part.leaving or self._held.get(part.p) is not part:
                continue  # fetched for a run of this partition given up since: its next owner processes it
            try:
                stream = subjects.stream_of(subject)
                msg: object = decode_zmq(subjects.unpack(data))
            except ProtocolError as e:
                stream, msg = subject, ProtocolError(f"NATS sequence {seq}: {e}")
            if part.taken and seq >= part.log.replay_until:  # the open takes are rebuilt: said once
                self.warn(
                    f"nats: partition {part.p}: {part.log.rebuilt} messages of its open takes rebuilt in "
                    f"{now - part.taken:.2f} s"
                )
                part.taken = 0.0
            if part.log.accept(seq, stream, msg):
                items.append((msg, now))  # type: ignore[arg-type]
        return items

    def tick(self, now: float) -> list[Item]:
        """After every turn of the loop (what it received is processed and published by now): the
        checkpoints move on and releases are confirmed."""
        if self._maintainer is None:
            self._maintainer = self.link.spawn(self._maintain())
        self._commit()
        return []

    def _commit(self) -> None:
        """Everything returned so far has been processed: each partition's checkpoint is where its
        log stands, and the releases returned are confirmed."""
        opened = False
        with self._lock:
            for part in self._held.values():
                part.snapshot = part.log.checkpoint()
                known = part.written.open if part.written is not None else {}
                opened |= any(known.get(s) != take for s, take in part.snapshot.open.items())
        if opened:  # a take began: its start is saved now, so that a takeover knows it whatever happens next
            self.link.loop.call_soon_threadsafe(self._poke.set)
        for part in self._released_now:
            self.link.loop.call_soon_threadsafe(part.released.set)
        self._released_now = []

    def leftover(self) -> int:
        """0: the frames not processed stay in JetStream for the partitions' next owner."""
        return 0

    @property
    def held(self) -> list[int]:
        with self._lock:
            return sorted(p for p, part in self._held.items() if not part.leaving)

    def close(self) -> None:
        """Write every partition's checkpoint (what the loop processed), give up its leases and
        say it has gone, so that the others take its partitions over at once; bounded."""
        if self._closing:
            return
        self._closing = True
        started = hasattr(self, "lease")  # the buckets are there
        if started:
            self._commit()
            try:
                self.link.call(self._leave(), 5.0)
            except Exception as e:
                self.warn(f"nats: leaving did not finish ({type(e).__name__}: {e}); its leases time out instead")
        self.link.close()
        self._rx.close()
        self._tx.close()
        if started:
            self.warn(
                f"nats: {self.takeovers} partition{'s' * (self.takeovers != 1)} taken over, {self.rebuilt} messages "
                f"rebuilt, truncated {self.truncated} (takes rebuilt from after their start: frames no longer kept)"
            )

    # -- the link's thread ----------------------------------------------------------------------------

    async def _buckets(self) -> float:
        from nats.js.api import KeyValueConfig
        from nats.js.errors import BadRequestError, BucketNotFoundError

        js = self.link.js
        buckets = {}
        for name, ttl in ((MONITORS, self.config.lease), (LEASES, self.config.lease), (CHECKPOINTS, None)):
            try:
                buckets[name] = await js.key_value(name)
            except BucketNotFoundError:
                try:
                    buckets[name] = await js.create_key_value(KeyValueConfig(bucket=name, ttl=ttl, history=1))
                except BadRequestError:  # made by another monitor meanwhile
                    buckets[name] = await js.key_value(name)
        self._monitors, self._leases, self._checkpoints = buckets[MONITORS], buckets[LEASES], buckets[CHECKPOINTS]
        status = await self._leases.status()
        lease = float(status.ttl or self.config.lease)
        if abs(lease - self.config.lease) > 1e-3:
            self.warn(f"nats: the leases last {lease:g} s, as the first monitor made them (not {self.config.lease:g})")
        return lease

    async def _maintain(self) -> None:
        failures = 0
        while not self._closing:
            self._poke.clear()
            try:
                await self._round()
                failures = 0
            except Exception as e:  # the server away: the client reconnects; the leases may lapse meanwhile
                failures += 1
                if failures == 1:
                    self.warn(f"nats: {type(e).__name__}: {e}; retrying")
            try:  # the next round in lease / 3 s, or at once when a take begins
                await asyncio.wait_for(self._poke.wait(), self.lease / 3)
            except asyncio.TimeoutError:
                pass

    async def _round(self) -> None:
        from nats.js.errors import KeyWrongLastSequenceError, NoKeysError

        await self._monitors.put(self.id, b"alive")
        running = [part for part in self._held.values() if not part.leaving]

        async def renew(part: _Partition) -> None:
            try:
                part.lease = await self._leases.update(_key(part.p), self.id.encode(), last=part.lease)
            except KeyWrongLastSequenceError:
                self.warn(f"nats: partition {part.p}'s lease lapsed and passed to another monitor; given up")
                self._drop(part, hand_over=False)

        async def save(part: _Partition) -> None:
            try:
                await self._save(part)
            except KeyWrongLastSequenceError:  # written by another monitor meanwhile: start again from that
                self.warn(f"nats: partition {part.p}'s checkpoint was written by another monitor; taken over again")
                self._drop(part, hand_over=False, again=True)

        async def claim(p: int) -> None:
            try:
                revision = await self._leases.create(_key(p), self.id.encode())
            except KeyWrongLastSequenceError:
                return  # still held by its last owner: its lease has not lapsed yet
            await self._take(p, revision)

        await asyncio.gather(*(renew(part) for part in running))  # the leases first: nothing may delay them
        try:
            alive = await self._monitors.keys()
        except NoKeysError:
            alive = []
        want = wanted(self.id, alive, self.partitions)
        kept = []
        for part in running:
            if part.leaving:
                continue
            if part.p in want:
                kept.append(part)
            else:
                self._drop(part, hand_over=True)  # another monitor wins it now: handed over
        await asyncio.gather(*(save(part) for part in kept), *(claim(p) for p in sorted(want - set(self._held))))

    async def _take(self, p: int, lease: int) -> None:
        from nats.js.errors import KeyNotFoundError

        try:
            entry = await self._checkpoints.get(_key(p))
            checkpoint, saved = Checkpoint.from_bytes(entry.value or b""), entry.revision
        except KeyNotFoundError:
            checkpoint, saved = None, None
        log = PartitionLog(checkpoint)
        start = log.start()

        info = await self.link.js.stream_info(subjects.FRAMES_STREAM)
        first = info.state.first_seq
        cut = [(stream, take) for stream, take in sorted(log.open.items()) if take[1] < first]
        for stream, (instance, begun) in cut:
            self.truncated += 1
            self.warn(
                f"nats: stream {stream!r} (instance {instance}): its take began at sequence {begun}, before the "
                f"first frame JetStream still keeps ({first}): rebuilt from there, so its keys may differ from "
                "an uninterrupted monitor's (keep more: --nats-retain)"
            )
        if not cut and first > start and info.state.messages:
            self.truncated += 1
            self.warn(
                f"nats: partition {p}: JetStream no longer keeps sequences {start} to {first - 1}, which no monitor "
                "had processed: takes begun there are rebuilt from the first frame kept (their first frames counted "
                "as no_skeleton), so their keys may differ from an uninterrupted monitor's (keep more: --nats-retain)"
            )
        part = _Partition(p, log, lease, saved)
        with self._lock:
            self._held[p] = part
        if checkpoint is not None:
            part.taken = time.perf_counter() if log.open else 0.0
            self.takeovers += 1
            opened = f", rebuilding {len(log.open)} open take{'s' * (len(log.open) != 1)}" if log.open else ""
            self.warn(f"nats: took partition {p} over from sequence {start}{opened}")
        part.task = asyncio.ensure_future(self._consume(part, max(start, 1)))

    async def _consume(self, part: _Partition, seq: int) -> None:
        """The partition's messages from ``seq`` on, pushed by the server into the loop's queue, until
        given up: JetStream's ordered consumer, which makes itself again from the next message when it
        misses one or falls silent (a server restart), and waits while the loop is behind."""
        from nats.js.api import ConsumerConfig, DeliverPolicy

        async def take(msg) -> None:
            self._push([(part, msg.metadata.sequence.stream, msg.subject, msg.data)])
            while len(self._raw) > _HIGH and not part.leaving:
                await asyncio.sleep(0.005)  # the loop is behind: the server waits too (flow control)

        sub = None
        while sub is None and not part.leaving:
            try:
                config = ConsumerConfig(deliver_policy=DeliverPolicy.BY_START_SEQUENCE, opt_start_seq=seq)
                sub = await self.link.js.subscribe(
                    subjects.partition_subjects(part.p),
                    stream=subjects.FRAMES_STREAM,
                    cb=take,
                    ordered_consumer=True,
                    config=config,
                    idle_heartbeat=0.5,
                )
            except Exception:  # the server away: again shortly
                await asyncio.sleep(0.2)
        try:
            await part.gone.wait()
        finally:
            if sub is not None:
                try:
                    await sub.unsubscribe()
                except Exception:
                    pass

    def _push(self, batch: list) -> None:
        with self._lock:
            wake = not self._raw
            self._raw.extend(batch)
        if wake:
            self._tx.send(b"x")

    def _drop(self, part: _Partition, hand_over: bool, again: bool = False) -> None:
        """Stop running ``part`` in the background (the round goes on renewing the other leases)."""
        with self._lock:
            part.leaving = True
        try:
            self._tx.send(b"x")  # the loop hands the monitor the Release
        except OSError:
            pass
        asyncio.ensure_future(self._give_up(part, hand_over, again))

    async def _give_up(self, part: _Partition, hand_over: bool, again: bool = False) -> None:
        """Stop running ``part`` (marked leaving): the loop releases its streams first; when handing
        over (the lease still ours), its checkpoint is written and its lease deleted, so that its next
        owner starts at once; ``again``: take it over again at once, from the checkpoint stored."""
        with self._lock:
            part.leaving = True
        if not self._closing:
            try:
                await asyncio.wait_for(part.released.wait(), 5.0)
            except asyncio.TimeoutError:
                hand_over = again = False  # the loop did not confirm: let the lease lapse instead of guessing
        part.gone.set()
        if part.task is not None:
            try:
                await asyncio.wait_for(part.task, 2.0)
            except Exception:  # its consumer could not say goodbye (the server away): it times out there
                part.task.cancel()
        if hand_over:
            try:
                part.lease = await self._leases.update(_key(part.p), self.id.encode(), last=part.lease)
                await self._save(part)
                await self._leases.delete(_key(part.p), last=part.lease)
            except Exception:  # the lease lapsed meanwhile, or the server is away: its next owner waits for it
                pass
        with self._lock:
            if self._held.get(part.p) is part:
                del self._held[part.p]
        self.rebuilt += part.log.rebuilt
        if again and not self._closing:
            await self._take(part.p, part.lease)

    async def _save(self, part: _Partition) -> None:
        with self._lock:
            snapshot = part.snapshot
        if snapshot is None or snapshot == part.written:
            return
        if part.saved is None:
            part.saved = await self._checkpoints.create(_key(part.p), snapshot.to_bytes())
        else:
            part.saved = await self._checkpoints.update(_key(part.p), snapshot.to_bytes(), last=part.saved)
        part.written = snapshot

    async def _leave(self) -> None:
        if self._maintainer is not None:
            self._maintainer.cancel()
        for part in list(self._held.values()):
            part.leaving = True
            await self._give_up(part, hand_over=True)
        try:
            await self._monitors.delete(self.id)
        except Exception:
            pass


def _key(p: int) -> str:
    return f"p{p}"
