"""Input adapters of the monitor: sockets whose waiting messages drain into the sans-IO core.

A :class:`~stream.live.ports.Source` binds where it is told, says where it bound, gives the poller
something to wait on, and on ``drain`` reads what is waiting (at most ``limit`` messages, each stamped
with its arrival time) and hands it to the :class:`~stream.live.monitor.Monitor` in one batch.

A new input (VMC, LSL) is one new module here with its source class and an ``open_source(cfg,
context)`` that returns it when the :class:`~stream.server.ServerConfig` asks for it, plus one entry
in :data:`OPENERS`; :func:`stream.server.serve` opens every source there.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from stream.live.ports import Source
from stream.sources import lsl, osc, vmc, zeromq
from stream.sources.osc import OscSource
from stream.sources.vmc import VmcSource
from stream.sources.zeromq import ZmqSource

__all__ = ["OPENERS", "OscSource", "Source", "VmcSource", "ZmqSource"]

#: Every input :func:`stream.server.serve` can open: ``open_source(cfg, zmq_context) -> Source | None``.
OPENERS: tuple[Callable[[Any, Any], Source | None], ...] = (
    zeromq.open_source,
    osc.open_source,
    vmc.open_source,
    lsl.open_source,
)
