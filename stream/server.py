"""The monitor's event loop: sources -> :class:`~stream.live.monitor.Monitor` (sans-IO) -> sinks.

Sources (:mod:`stream.sources`, every one in its ``OPENERS`` that the
:class:`ServerConfig` asks for): a ZeroMQ SUB that binds (replays connect to it;
many can) and/or a UDP port for OSC. Sinks (:mod:`stream.sinks`, likewise):
keyframe events on a ZeroMQ PUB (``keyframe.<stream>``, JSON) and/or as OSC
``/keyframe`` datagrams. Whatever is waiting is drained and handled as one
batch, so a monitor that falls behind catches up with bigger, cheaper batches
instead of dropping frames.

Stopping (Ctrl-C, SIGTERM, ``stop``, ``--until-end``, ``--idle-exit``) winds down in bounded
time and loses nothing silently: what is already queued in every source is processed for up
to :data:`DRAIN_SECONDS`, every open stream is ended (its last keyframes published, its
recording finished), and what is still waiting then is read without processing and counted
(``unprocessed`` in the last line). A second Ctrl-C skips to the count.
"""

from __future__ import annotations

import signal
import socket
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass

from replay.wire.endpoints import DEFAULT_EVENTS
from stream import sinks as _sinks
from stream import sources as _sources
from stream.live.events import LiveEvent
from stream.live.monitor import Monitor
from stream.live.ports import EventSink, Source

__all__ = ["COUNT_SECONDS", "DRAIN_SECONDS", "DEFAULT_EVENTS", "ServerConfig", "ServingThread", "serve"]

_DRAIN = 5_000  # messages taken from one socket before the batch is handled (a stop is seen between batches)
_WIND_DOWN_BATCH = 500  # ... while winding down: small, so that its deadline is kept
#: At a stop: how long what is queued is still processed, and then how long what is left is read
#: (and counted) until the sources are quiet.
DRAIN_SECONDS = 1.0
COUNT_SECONDS = 2.0  # reading without processing is quick: 100,000 messages (the queue's bound) in about 0.3 s
_QUIET = 0.05  # seconds without a message that count as quiet


@dataclass
class ServerConfig:
    zmq: str | None = None  # endpoint to bind for mocap input
    osc_port: int | None = None  # UDP port for OSC input (on osc_host)
    osc_host: str = "127.0.0.1"  # where the UDP sources (OSC, VMC) bind: 0.0.0.0 for senders on a LAN
    vmc_port: int | None = None  # UDP port for VMC input (on vmc_host, or osc_host)
    vmc_host: str | None = None  # where the VMC source binds, when not osc_host
    vmc_stream: str | None = None  # the first VMC sender's stream name (default vmc-HOST-PORT)
    vmc_fps: float | None = None  # VMC senders' frame rate (default: estimated from their first frames)
    lsl: str | None = None  # LSL MoCap streams to take: a name, or "" for every one (None: no LSL)
    lsl_skeleton: str | None = None  # a motion file whose skeleton LSL streams without one take
    events_lsl: str | None = None  # an LSL marker outlet of this name for keyframe events
    record: str | None = None  # a folder: every stream as DIR/<stream>.bvh and its events as .keys.jsonl
    export_gltf: bool = False  # with record: each stream's keyed glTF beside its BVH when it ends
    events: str | None = None  # endpoint to bind for events (kfm monitor: DEFAULT_EVENTS); none unless asked
    events_osc: tuple[str, int] | None = None  # where to send /keyframe
    stats_every: float = 5.0  # seconds between count lines (0: only at exit)
    until_end: bool = False  # stop once every stream seen has ended
    idle_exit: float | None = None  # stop after this many seconds without input (from the start, until input comes)


def serve(
    monitor: Monitor, cfg: ServerConfig, stop: threading.Event | None = None, log=None, ready=None, also=None
) -> Monitor:
    """Run until ``stop`` is set (or the config's exit condition); returns the monitor.

    ``ready(bound)`` is called once the sockets are bound, with the actual
    endpoints (a ``tcp://127.0.0.1:0`` endpoint gets a free port);
    ``also(events)`` gets every batch of events after they are published.
    """
    import zmq

    from stream.live.model import warm_up

    warm_up()
    stop = stop or threading.Event()
    hurry = threading.Event()  # a second Ctrl-C: stop processing what is queued, only count it
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    ctx: zmq.Context = zmq.Context.instance()
    poller = zmq.Poller()
    sources: list[Source] = []
    sinks: list[EventSink] = []
    bound: dict = {}
    running = False
    try:
        for open_source in _sources.OPENERS:
            source = open_source(cfg, ctx)
            if source is not None:
                sources.append(source)
                bound[source.name] = source.address
                poller.register(source.pollable(), zmq.POLLIN)
        for open_sink in _sinks.OPENERS:
            sink = open_sink(cfg, ctx)
            if sink is not None:
                sinks.append(sink)
                bound[sink.name] = sink.address
                if hasattr(sink, "frames") and hasattr(sink, "skeleton"):  # a FrameTap too: a recorder
                    monitor.taps.append(sink)  # type: ignore[arg-type]  # checked by its methods

        def publish(events: list[LiveEvent]) -> None:
            for sink in sinks:
                sink.publish(events)
            if also is not None:
                also(events)

        monitor.on_event = publish
        if ready is not None:
            ready(bound)
        running = True
        with _stop_on_signals(stop, hurry):
            last_input = time.perf_counter()
            lines = _CountLines(monitor, sources, log, cfg.stats_every)
            while not stop.is_set():
                waiting = dict(poller.poll(100))
                for source in _ready(sources, waiting):
                    source.drain(monitor, _DRAIN)
                    last_input = time.perf_counter()
                now = time.perf_counter()
                for source in sources:
                    source.tick(monitor, now)
                lines.tick(now, last_input)
                if cfg.until_end and monitor.all_ended():
                    break
                if cfg.idle_exit is not None and now - last_input >= cfg.idle_exit:
                    break
            _wind_down(monitor, sources, poller, hurry)
    finally:
        if running:
            log(f"kfm monitor: {monitor.summary()}")
        for source in sources:
            source.close()
        for sink in sinks:
            sink.close()
    return monitor


class _CountLines:
    """A count line every ``every`` seconds (0: none), but never the same twice: an idle monitor
    says once that it waits."""

    def __init__(self, monitor: Monitor, sources: list[Source], log, every: float) -> None:
        self.monitor, self.sources, self.log, self.every = monitor, sources, log, every
        self.last = time.perf_counter()
        self.said = monitor.counts.as_dict()
        self.waiting = False

    def tick(self, now: float, last_input: float) -> None:
        if not self.every or now - self.last < self.every:
            return
        self.last = now
        counts = self.monitor.counts.as_dict()
        if counts != self.said:
            self.log(f"kfm monitor: {self.monitor.summary()}")
            self.said, self.waiting = counts, False
        elif not self.waiting:
            self.waiting = True
            if any(counts.values()):
                self.log(f"kfm monitor: no input for {now - last_input:.0f} s; waiting (the counts as last said)")
            else:
                self.log(f"kfm monitor: waiting for input on {', '.join(str(s.address) for s in self.sources)}")


def _ready(sources: list[Source], waiting: dict) -> list[Source]:
    """The sources the poller found something waiting on (a plain socket is reported by itself or
    by its file descriptor)."""
    out = []
    for source in sources:
        p = source.pollable()
        if p in waiting or (isinstance(p, socket.socket) and p.fileno() in waiting):
            out.append(source)
    return out


def _wind_down(monitor: Monitor, sources: list[Source], poller, hurry: threading.Event) -> None:
    """Process what is queued for up to DRAIN_SECONDS, end every open stream, then read what is
    still waiting until the sources are quiet (up to COUNT_SECONDS: a sender that goes on sending
    is said to) and count its frames."""
    deadline = time.perf_counter() + DRAIN_SECONDS
    while not hurry.is_set() and time.perf_counter() < deadline:
        ready = _ready(sources, dict(poller.poll(int(_QUIET * 1000))))
        if not ready:
            break  # quiet: nothing queued, nothing arriving
        for source in ready:
            source.drain(monitor, _WIND_DOWN_BATCH)
    monitor.end_all()
    deadline = time.perf_counter() + COUNT_SECONDS
    while True:
        ready = _ready(sources, dict(poller.poll(int(_QUIET * 1000))))
        if not ready:
            return
        if time.perf_counter() >= deadline:
            monitor.warn(f"frames were still arriving {COUNT_SECONDS:g} s after the stop: those are not counted")
            return
        for source in ready:
            monitor.counts.unprocessed += source.leftover()


@contextmanager
def _stop_on_signals(stop: threading.Event, hurry: threading.Event):
    """In the main thread: SIGINT and SIGTERM set ``stop`` (the loop ends and winds down), a second
    one ``hurry``, instead of raising inside whatever the loop was doing. Elsewhere: nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handle(signum, frame) -> None:
        (hurry if stop.is_set() else stop).set()

    old = {sig: signal.signal(sig, handle) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


class ServingThread:
    """:func:`serve` on a daemon thread, for a monitor inside another program (the demo, tests,
    benchmarks). :meth:`start` returns the bound endpoints once the sockets are open (or raises
    what ``serve`` raised); :meth:`join` waits for it to end by itself (``until_end``,
    ``idle_exit``); :meth:`stop` ends it. Every wait is bounded."""

    def __init__(self, monitor: Monitor, cfg: ServerConfig, also=None, log=None) -> None:
        self.monitor, self.cfg = monitor, cfg
        self.bound: dict = {}
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._started = threading.Event()
        self._also = also
        self._log = log or (lambda line: None)
        self._thread = threading.Thread(target=self._run, name="kfm-monitor", daemon=True)

    def _run(self) -> None:
        try:
            serve(self.monitor, self.cfg, self._stop, self._log, self._ready, self._also)
        except BaseException as e:  # handed to start() or join(), in the caller's thread
            self.error = e
        finally:
            self._started.set()

    def _ready(self, bound: dict) -> None:
        self.bound.update(bound)
        self._started.set()

    def start(self, timeout: float = 60.0) -> dict:
        """Start serving; the endpoints it bound (``tcp://127.0.0.1:0`` gets a free port)."""
        self._thread.start()
        if not self._started.wait(timeout):
            self.stop(1.0)
            raise TimeoutError(f"the monitor did not start within {timeout:g} s")
        if self.error is not None:
            raise self.error
        return self.bound

    @property
    def running(self) -> bool:
        """Serving now (started and not ended)."""
        return self._thread.is_alive()

    def join(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for it to end by itself, in short steps (a signal is handled at
        once); True if it ended. Raises what ``serve`` raised."""
        deadline = time.monotonic() + timeout
        while self._thread.is_alive() and time.monotonic() < deadline:
            self._thread.join(min(0.1, max(deadline - time.monotonic(), 0.0)))
        if self.error is not None:
            raise self.error
        return not self._thread.is_alive()

    def stop(self, timeout: float = 1.0) -> bool:
        """Ask it to end and wait up to ``timeout`` s; True if it ended."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()
