"""Playback: recorded motion paced onto the wire (:mod:`~replay.playback.pacing`) through one of
the transports (:mod:`~replay.playback.senders`)."""

from replay.playback.pacing import Replayer, ReplayStats, terminal_progress
from replay.playback.senders import LslSender, OscSender, VmcSender, ZmqSender

__all__ = ["LslSender", "OscSender", "ReplayStats", "Replayer", "VmcSender", "ZmqSender", "terminal_progress"]
