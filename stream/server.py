"""The monitor's event loop: sources -> :class:`~stream.live.monitor.Monitor` (sans-IO) -> sinks.

Sources (:mod:`stream.sources`, every one in its ``OPENERS`` that the
:class:`ServerConfig` asks for): a ZeroMQ SUB that binds (replays connect to it;
many can) and/or a UDP port for OSC. Sinks (:mod:`stream.sinks`, likewise):
keyframe events on a ZeroMQ PUB (``keyframe.<stream>``, JSON) and/or as OSC
``/keyframe`` datagrams. Whatever is waiting is drained and handled as one
batch, so a monitor that falls behind catches up with bigger, cheaper batches
instead of dropping frames.
"""

from __future__ import annotations

import socket
import sys
import threading
import time
from dataclasses import dataclass

from stream import sinks as _sinks
from stream import sources as _sources
from stream.live.events import LiveEvent
from stream.live.monitor import Monitor
from stream.live.ports import EventSink, Source

__all__ = ["DEFAULT_EVENTS", "ServerConfig", "ServingThread", "serve"]

#: Where ``kfm monitor`` publishes keyframe events by default.
DEFAULT_EVENTS = "tcp://127.0.0.1:5571"
_DRAIN = 20_000  # messages taken from one socket before the batch is handled


@dataclass
class ServerConfig:
    zmq: str | None = None  # endpoint to bind for mocap input
    osc_port: int | None = None  # UDP port for OSC input (on osc_host)
    osc_host: str = "127.0.0.1"  # where the UDP sources (OSC, VMC) bind: 0.0.0.0 for senders on a LAN
    vmc_port: int | None = None  # UDP port for VMC input (on osc_host)
    vmc_stream: str | None = None  # the first VMC sender's stream name (default vmc-HOST-PORT)
    vmc_fps: float | None = None  # VMC senders' frame rate (default: estimated from their first frames)
    lsl: str | None = None  # LSL MoCap streams to take: a name, or "" for every one (None: no LSL)
    lsl_skeleton: str | None = None  # a motion file whose skeleton LSL streams without one take
    events_lsl: str | None = None  # an LSL marker outlet of this name for keyframe events
    record: str | None = None  # a folder: every stream as DIR/<stream>.bvh and its events as .keys.jsonl
    export_gltf: bool = False  # with record: each stream's keyed glTF beside its BVH when it ends
    events: str | None = DEFAULT_EVENTS  # endpoint to bind for events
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
        last_stats = last_input = time.perf_counter()
        while not stop.is_set():
            waiting = dict(poller.poll(100))
            for source in sources:
                p = source.pollable()
                # the poller reports a plain socket by itself or by its file descriptor
                if p in waiting or (isinstance(p, socket.socket) and p.fileno() in waiting):
                    source.drain(monitor, _DRAIN)
                    last_input = time.perf_counter()
            now = time.perf_counter()
            for source in sources:
                source.tick(monitor, now)
            if cfg.stats_every and now - last_stats >= cfg.stats_every:
                log(f"kfm monitor: {monitor.summary()}")
                last_stats = now
            if cfg.until_end and monitor.all_ended():
                break
            if cfg.idle_exit is not None and now - last_input >= cfg.idle_exit:
                break
    finally:
        if running:
            log(f"kfm monitor: {monitor.summary()}")
        for source in sources:
            source.close()
        for sink in sinks:
            sink.close()
    return monitor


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
