"""Live streams over many monitors on NATS JetStream (docs/scale.md).

The replays publish every stream's messages to JetStream, which keeps them and partitions the
stream names (:mod:`replay.wire.nats`). Each monitor holds a lease on some partitions
(:mod:`stream.cluster.assign` says which: rendezvous hashing over the monitors alive), consumes
their frames (:mod:`stream.cluster.source`) and publishes their events, with ids the server
deduplicates (:mod:`stream.cluster.sink`). A monitor that takes a partition over rebuilds each
open take from its first frame: the processor is deterministic, so its state is the same, and
:mod:`stream.cluster.takes` says which retained messages to hand it and where the partition stands.
"""

from stream.cluster.sink import EventReader, NatsEventsConfig
from stream.cluster.source import NatsConfig

__all__ = ["EventReader", "NatsConfig", "NatsEventsConfig"]
