"""The monitor's sockets: a thin loop around :class:`~stream.monitor.Monitor`.

Input: a ZeroMQ SUB that binds (replays connect to it; many can) and/or a
UDP port for OSC. Output: keyframe events on a ZeroMQ PUB (``keyframe.<stream>``,
JSON) and/or as OSC ``/keyframe`` datagrams. Whatever is waiting is drained
and handled as one batch, so a monitor that falls behind catches up with
bigger, cheaper batches instead of dropping frames.
"""

from __future__ import annotations

import socket
import sys
import threading
import time
from dataclasses import dataclass

from replay import protocol
from replay.replayer import HWM

from .events import KeyframeEvent
from .monitor import Monitor

__all__ = ["DEFAULT_EVENTS", "ServerConfig", "serve"]

#: Where ``kfm monitor`` publishes keyframe events by default.
DEFAULT_EVENTS = "tcp://127.0.0.1:5571"
_DRAIN = 20_000  # messages taken from one socket before the batch is handled


@dataclass
class ServerConfig:
    zmq: str | None = None  # endpoint to bind for mocap input
    osc_port: int | None = None  # UDP port for OSC input (on osc_host)
    osc_host: str = "127.0.0.1"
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

    from .processor import warm_up

    warm_up()
    stop = stop or threading.Event()
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    ctx: zmq.Context = zmq.Context.instance()
    poller = zmq.Poller()
    sub = pub = udp = osc_out = None
    bound = {}
    running = False
    try:
        if cfg.zmq:
            sub = ctx.socket(zmq.SUB)
            sub.setsockopt(zmq.RCVHWM, HWM)
            sub.setsockopt(zmq.LINGER, 0)
            sub.setsockopt(zmq.SUBSCRIBE, b"mocap.")
            sub.bind(cfg.zmq)
            bound["zmq"] = sub.getsockopt(zmq.LAST_ENDPOINT).decode()
            poller.register(sub, zmq.POLLIN)
        if cfg.osc_port is not None:
            udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            udp.bind((cfg.osc_host, cfg.osc_port))
            udp.setblocking(False)
            bound["osc_port"] = udp.getsockname()[1]
            poller.register(udp, zmq.POLLIN)
        if cfg.events:
            pub = ctx.socket(zmq.PUB)
            pub.setsockopt(zmq.SNDHWM, HWM)
            pub.setsockopt(zmq.LINGER, 1000)
            pub.bind(cfg.events)
            bound["events"] = pub.getsockopt(zmq.LAST_ENDPOINT).decode()
        if cfg.events_osc:
            osc_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def publish(events: list[KeyframeEvent]) -> None:
            for e in events:
                doc = e.to_json()
                if pub is not None:
                    pub.send_multipart(protocol.encode_event(doc))
                if osc_out is not None and cfg.events_osc is not None:
                    osc_out.sendto(protocol.event_osc(doc), cfg.events_osc)
            if also is not None:
                also(events)

        monitor.on_event = publish
        if ready is not None:
            ready(bound)
        running = True
        last_stats = last_input = time.perf_counter()
        while not stop.is_set():
            ready_socks = dict(poller.poll(100))
            if sub is not None and sub in ready_socks:
                batch: list = []
                while len(batch) < _DRAIN:
                    try:
                        parts = sub.recv_multipart(zmq.NOBLOCK, copy=True)
                    except zmq.Again:
                        break
                    batch.append((parts, time.perf_counter()))
                monitor.handle_zmq(batch)
                last_input = time.perf_counter()
            if udp is not None and (udp in ready_socks or udp.fileno() in ready_socks):
                batch = []
                while len(batch) < _DRAIN:
                    try:
                        dgram = udp.recv(65535)
                    except BlockingIOError:
                        break
                    batch.append((dgram, time.perf_counter()))
                monitor.handle_osc(batch)
                last_input = time.perf_counter()
            now = time.perf_counter()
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
        for s in (sub, pub):
            if s is not None:
                s.close()
        for s in (udp, osc_out):
            if s is not None:
                s.close()
    return monitor
