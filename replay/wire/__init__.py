"""The wire: what a stage sends and how, as pure codecs (no sockets).

- :mod:`~replay.wire.messages`: the typed messages every transport decodes to, their bounds and
  :class:`ProtocolError`;
- :mod:`~replay.wire.zeromq`: the mocap protocol as ZeroMQ multipart messages;
- :mod:`~replay.wire.osc`: one bounded OSC reader and one builder, and the mocap protocol over OSC;
- :mod:`~replay.wire.vmc`: VMC's packets (OSC, through :mod:`~replay.wire.osc`);
- :mod:`~replay.wire.lsl`: a mocap stream's Lab Streaming Layer description;
- :mod:`~replay.wire.endpoints`: the default endpoints and ``HOST:PORT``.

The names below are the mocap protocol's (``docs/protocol.md``), importable from here.
"""

from replay.wire.messages import (
    BATCH_VERSION,
    MAX_ASSEMBLING,
    MAX_BATCH,
    MAX_HEADER,
    MAX_ID,
    MAX_NAME,
    MAX_SEQ,
    MAX_SKELETON_HEADER,
    OSC_SAFE_DATAGRAM,
    PROTOCOL_VERSION,
    ROTATIONS,
    EndMessage,
    FrameMessage,
    FramesMessage,
    Message,
    ProtocolError,
    SkeletonMessage,
    skeleton_header,
)
from replay.wire.osc import SkeletonAssembler, decode_osc, end_osc, frame_osc, frames_osc, skeleton_osc
from replay.wire.zeromq import decode_zmq, decode_zmq_many, encode_end, encode_frame, encode_frames, encode_skeleton

__all__ = [
    "BATCH_VERSION",
    "MAX_ASSEMBLING",
    "MAX_BATCH",
    "MAX_HEADER",
    "MAX_ID",
    "MAX_NAME",
    "MAX_SEQ",
    "MAX_SKELETON_HEADER",
    "OSC_SAFE_DATAGRAM",
    "PROTOCOL_VERSION",
    "ROTATIONS",
    "EndMessage",
    "FrameMessage",
    "FramesMessage",
    "Message",
    "ProtocolError",
    "SkeletonAssembler",
    "SkeletonMessage",
    "decode_osc",
    "decode_zmq",
    "decode_zmq_many",
    "encode_end",
    "encode_frame",
    "encode_frames",
    "encode_skeleton",
    "end_osc",
    "frame_osc",
    "frames_osc",
    "skeleton_header",
    "skeleton_osc",
]
