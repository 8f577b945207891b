"""Input adapters of the monitor: sockets whose waiting messages are read and decoded for the
sans-IO core.

Each input is a frozen config beside its source (:class:`ZmqConfig`, :class:`OscConfig`,
:class:`VmcConfig`, :class:`LslConfig`, and the studios' systems: :class:`NatNetConfig`,
:class:`MvnConfig`, :class:`RokokoConfig`, :class:`NeuronConfig`) whose ``open(context, warn)`` binds and returns a
:class:`~stream.live.ports.Source`: it says where it bound, gives the poller something to wait
on, and on ``receive`` reads what is waiting (at most ``limit`` messages, each stamped with its
arrival time) and returns it decoded, errors included, for :meth:`Monitor.handle
<stream.live.monitor.Monitor.handle>`. A new input is one new module here; the loop does not
change.
"""

from __future__ import annotations

from stream.live.ports import Source
from stream.sources.lsl import LslConfig, LslSource
from stream.sources.natnet import NatNetConfig, NatNetSource
from stream.sources.osc import OscConfig, OscSource
from stream.sources.studio import MvnConfig, NeuronConfig, RokokoConfig, UdpBodySource
from stream.sources.vmc import VmcConfig, VmcSource
from stream.sources.zeromq import ZmqConfig, ZmqSource

__all__ = [
    "LslConfig",
    "LslSource",
    "MvnConfig",
    "NatNetConfig",
    "NatNetSource",
    "NeuronConfig",
    "OscConfig",
    "OscSource",
    "RokokoConfig",
    "Source",
    "UdpBodySource",
    "VmcConfig",
    "VmcSource",
    "ZmqConfig",
    "ZmqSource",
]
