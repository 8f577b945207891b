"""A recorded motion sent as the studios' systems send theirs, so that a setup can be tried without
the hardware: :class:`NatNetServer` (Motive: a NatNet server that answers connect and
data-description requests and sends frames to the clients that connected), :class:`MvnSender`
(MVN's network streamer), :class:`RokokoSender` (Studio Live's custom streaming) and
:class:`NeuronSender` (Axis Neuron's BVH broadcast). Each maps the motion's joints to the humanoid
bones (:func:`replay.bonemap.map_skeleton`) and sends those the system has, named as it names
them; they have the :class:`~replay.playback.senders.VmcSender`'s interface, for
:class:`~replay.playback.pacing.Replayer`."""

from __future__ import annotations

import select
import socket
import time

import numpy as np

from replay import bonemap, humanoid
from replay.humanoid import human_parent
from replay.kinematics import forward_kinematics
from replay.skeleton import Motion
from replay.wire import mvn, natnet, neuron, rokoko
from replay.wire.messages import ProtocolError

__all__ = ["MOTIVE_NAMES", "MvnSender", "NatNetServer", "NeuronSender", "RokokoSender"]


def _motive() -> dict[str, str]:
    names = {"Hips": "Hip", "Spine": "Ab", "Chest": "Chest", "Neck": "Neck", "Head": "Head"}
    for side, s in (("Left", "L"), ("Right", "R")):
        names |= {f"{side}Shoulder": f"{s}Shoulder", f"{side}UpperArm": f"{s}UArm", f"{side}LowerArm": f"{s}FArm"}
        names |= {f"{side}Hand": f"{s}Hand", f"{side}UpperLeg": f"{s}Thigh", f"{side}LowerLeg": f"{s}Shin"}
        names |= {f"{side}Foot": f"{s}Foot", f"{side}Toes": f"{s}Toe"}
    return names


#: The humanoid bones Motive's baseline skeleton has, by Motive's names.
MOTIVE_NAMES: dict[str, str] = _motive()
#: MVN's segments, by humanoid bone.
MVN_NAMES: dict[str, str] = {
    "Hips": "Pelvis",
    "Spine": "L5",
    "Chest": "L3",
    "UpperChest": "T8",
    "Neck": "Neck",
    "Head": "Head",
}
for _side in ("Left", "Right"):
    MVN_NAMES |= {f"{_side}{b}": f"{_side}{m}" for b, m in (("Shoulder", "Shoulder"), ("UpperArm", "UpperArm"))}
    MVN_NAMES |= {
        f"{_side}{b}": f"{_side}{m}" for b, m in (("LowerArm", "ForeArm"), ("Hand", "Hand"), ("UpperLeg", "UpperLeg"))
    }
    MVN_NAMES |= {
        f"{_side}{b}": f"{_side}{m}" for b, m in (("LowerLeg", "LowerLeg"), ("Foot", "Foot"), ("Toes", "Toe"))
    }
#: Rokoko's body joints, by humanoid bone.
ROKOKO_NAMES: dict[str, str] = {"Hips": "hip", "Spine": "spine", "Chest": "chest", "Neck": "neck", "Head": "head"}
for _side in ("left", "right"):
    _S = _side.capitalize()
    ROKOKO_NAMES |= {f"{_S}Shoulder": f"{_side}Shoulder", f"{_S}UpperArm": f"{_side}UpperArm"}
    ROKOKO_NAMES |= {f"{_S}LowerArm": f"{_side}LowerArm", f"{_S}Hand": f"{_side}Hand", f"{_S}UpperLeg": f"{_side}UpLeg"}
    ROKOKO_NAMES |= {f"{_S}LowerLeg": f"{_side}Leg", f"{_S}Foot": f"{_side}Foot", f"{_S}Toes": f"{_side}Toe"}
#: Axis Neuron's bones, by humanoid bone.
NEURON_NAMES: dict[str, str] = {
    "Hips": "Hips",
    "Spine": "Spine",
    "Chest": "Spine1",
    "UpperChest": "Spine2",
    "Neck": "Neck",
    "Head": "Head",
}
for _S in ("Left", "Right"):
    NEURON_NAMES |= {f"{_S}Shoulder": f"{_S}Shoulder", f"{_S}UpperArm": f"{_S}Arm", f"{_S}LowerArm": f"{_S}ForeArm"}
    NEURON_NAMES |= {
        f"{_S}Hand": f"{_S}Hand",
        f"{_S}UpperLeg": f"{_S}UpLeg",
        f"{_S}LowerLeg": f"{_S}Leg",
        f"{_S}Foot": f"{_S}Foot",
    }


def _xyz(v) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


class _Body:
    """The motion's humanoid bones that a system names (``names``: humanoid bone -> its name):
    ``bones`` (its names), ``parents``, local translations (T, B, 3) metres and rotations (T, B, 4),
    world positions and rotations, right-handed Y up."""

    def __init__(self, motion: Motion, names: dict[str, str], extra: dict[str, str] | None = None) -> None:
        self.map = bonemap.map_skeleton(motion.skeleton, extra, motion.positions[0] if motion.n_frames else None)
        pairs = [(b, j) for b, j in self.map.pairs if b in names]
        if not pairs or pairs[0][0] != "Hips":
            raise ProtocolError("no joint of the motion stands for the hips, so there is no body to send")
        self.humanoid = tuple(b for b, _ in pairs)
        self.bones = tuple(names[b] for b in self.humanoid)
        present = set(self.humanoid)
        self.parents = np.array(
            [-1] + [self.humanoid.index(human_parent(b, present)) for b in self.humanoid[1:]],  # type: ignore[arg-type]
            dtype=np.intp,
        )
        self.local_pos, self.local_rot = humanoid.humanoid_transforms(motion, pairs)
        self.world_pos, self.world_rot = forward_kinematics(self.parents, self.local_pos, self.local_rot)


class _Udp:
    """A UDP sender to ``host:port``; no skeleton or end message of its own."""

    def __init__(self, host: str, port: int) -> None:
        self.address = (host, port)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def wait_for_subscriber(self, timeout: float) -> bool:
        return True  # UDP has no subscribers to wait for

    def skeleton(self, header: dict) -> None:
        pass

    def frames(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        for k in range(len(positions)):  # one datagram per frame
            self.frame(stream, instance, seq + k, fps, skeleton_id, positions[k])

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        raise NotImplementedError

    def end(self, stream, instance, seq) -> None:
        pass  # the systems have no end of stream: a receiver sees it fall silent

    def close(self, linger: float | None = None) -> None:
        self.socket.close()


class MvnSender(_Udp):
    """MVN's network streamer: per frame a type 02 datagram (segment positions and quaternions),
    each second the character's meta data (type 12, its name) and scale (type 13, the null pose)."""

    def __init__(
        self, motion: Motion, host: str, port: int, name: str = "Actor", character: int = 0, extra=None
    ) -> None:
        super().__init__(host, port)
        self.body = _Body(motion, MVN_NAMES, extra)
        by_name = {v: k for k, v in mvn.SEGMENTS.items()}
        self.ids = np.array([by_name[b] for b in self.body.bones])
        self.name, self.character = name, character
        self._told = -1e9

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        i = seq % len(self.body.world_pos)
        now = time.monotonic()
        if now - self._told >= 1.0:  # for receivers that start late
            self.socket.sendto(mvn.encode_meta(self.character, self.name, seq), self.address)
            names = dict(zip(self.ids.tolist(), self.body.bones))
            self.socket.sendto(mvn.encode_scale(self.character, names, self.body.world_pos[0]), self.address)
            self._told = now
        datagram = mvn.encode_pose(
            seq, seq / fps, self.character, self.ids, self.body.world_pos[i], self.body.world_rot[i]
        )
        self.socket.sendto(datagram, self.address)


class RokokoSender(_Udp):
    """Studio Live's custom streaming, JSON v3 (``lz4``: LZ4-framed, as newer Studio versions send)."""

    def __init__(
        self, motion: Motion, host: str, port: int, name: str = "Actor", lz4: bool = False, extra=None
    ) -> None:
        super().__init__(host, port)
        self.body = _Body(motion, ROKOKO_NAMES, extra)
        self.name, self.lz4 = name, lz4

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        i = seq % len(self.body.world_pos)
        actor = (self.name, self.body.bones, self.body.world_pos[i], self.body.world_rot[i])
        self.socket.sendto(rokoko.encode(fps, seq / fps, [actor], self.lz4), self.address)


class NeuronSender(_Udp):
    """Axis Neuron's BVH broadcast of its standard 59 bones (bones the motion has no joint for keep
    the rest pose at their parent), with displacement unless ``displacement`` is False."""

    def __init__(
        self, motion: Motion, host: str, port: int, name: str = "Avatar", displacement=True, extra=None
    ) -> None:
        super().__init__(host, port)
        self.body = _Body(motion, NEURON_NAMES, extra)
        rows = [neuron.BONES.index(b) for b in self.body.bones]
        t = np.zeros((motion.n_frames, len(neuron.BONES), 3))
        q = np.zeros((motion.n_frames, len(neuron.BONES), 4))
        q[..., 3] = 1.0
        t[:, rows], q[:, rows] = self.body.local_pos, self.body.local_rot
        self.translations, self.rotations = t, q
        self.name, self.displacement = name, displacement
        self.values = neuron.frame_values(t, q, displacement)  # every frame's floats at once: no Euler per frame

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        i = seq % len(self.values)
        self.socket.sendto(neuron.encode_values(0, self.name, seq, self.values[i], self.displacement), self.address)


class NatNetServer:
    """Motive as far as a NatNet client can tell: a command socket on ``host:port`` that answers
    ``NAT_CONNECT`` (server info, NatNet ``version``) and ``NAT_REQUEST_MODELDEF`` (one skeleton
    ``name`` of the motion's humanoid bones, Motive's names), and sends each frame in unicast to
    every client that connected (the address its requests came from), at most :data:`MAX_CLIENTS`,
    or with ``multicast`` (a group) to that group's ``data_port`` instead, out of ``host``'s
    interface with a TTL of 1 (the local network); ``others``: frames hold a rigid body, markers and
    devices besides, as a stage's do."""

    MAX_CLIENTS = 16

    def __init__(
        self,
        motion: Motion,
        host: str,
        port: int,
        name="Skeleton",
        version=(4, 1, 0, 0),
        others=False,
        extra=None,
        multicast: str | None = None,
        data_port: int = natnet.DATA_PORT,
    ):
        self.body = _Body(motion, MOTIVE_NAMES, extra)
        self.version, self.others = tuple(version), others
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.socket.bind((host, port))
            if multicast:
                self.socket.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(host))
                self.socket.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        except OSError:
            self.socket.close()
            raise
        self.socket.setblocking(False)
        self.port = self.socket.getsockname()[1]
        self.address = (host, self.port)
        self.group = None if multicast is None else (multicast, data_port)
        self.clients: dict[tuple, float] = {}
        self.described: set[tuple] = set()  # clients that asked for the data descriptions
        ids = np.arange(1, len(self.body.bones) + 1)
        bones = tuple(
            natnet.BoneDescription(
                f"{name}_{b}", int(ids[k]), int(self.body.parents[k] + 1), _xyz(self.body.local_pos[0, k])
            )
            for k, b in enumerate(self.body.bones)
        )
        self.model = natnet.encode_model([natnet.SkeletonDescription(name, 1, bones)], self.version)
        self.bone_ids = (1 << 16) | ids

    def serve(self) -> None:
        """Answer every request waiting."""
        while True:
            try:
                data, client = self.socket.recvfrom(1 << 16)
            except (BlockingIOError, ConnectionRefusedError):
                return
            try:
                kind, _ = natnet.read_packet(data)
            except ProtocolError:
                continue
            if kind == natnet.NAT_CONNECT:
                if client in self.clients or len(self.clients) < self.MAX_CLIENTS:
                    self.clients[client] = time.monotonic()
                data_port = natnet.DATA_PORT if self.group is None else self.group[1]
                info = natnet.encode_server_info(
                    "Motive (kfm replay)", (3, 1, 0, 0), self.version, data_port, self.group is not None
                )
                self._send(info, client)
            elif kind == natnet.NAT_REQUEST_MODELDEF:
                self._send(self.model, client)
                if client in self.clients:
                    self.described.add(client)
            elif kind == natnet.NAT_KEEPALIVE and client in self.clients:
                self.clients[client] = time.monotonic()

    def _send(self, data: bytes, client) -> None:
        try:
            self.socket.sendto(data, client)
        except OSError:  # a client that went away
            self.clients.pop(client, None)
            self.described.discard(client)

    def wait_for_subscriber(self, timeout: float) -> bool:
        """Wait for a client that connected and asked for the descriptions (so that it can read the
        first frame); True once there is one."""
        deadline = time.monotonic() + timeout
        while not self.described:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            select.select([self.socket], [], [], left)
            self.serve()
        return True

    def skeleton(self, header: dict) -> None:
        self.serve()

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        self.serve()
        i = seq % len(self.body.local_pos)
        skeleton = (1, self.bone_ids, self.body.local_pos[i], self.body.local_rot[i])
        data = natnet.encode_frame(seq, [skeleton], seq / fps, self.version, self.others)
        if self.group is not None:
            self.socket.sendto(data, self.group)
            return
        for client in list(self.clients):
            self._send(data, client)

    def frames(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        for k in range(len(positions)):
            self.frame(stream, instance, seq + k, fps, skeleton_id, positions[k])

    def end(self, stream, instance, seq) -> None:
        self.serve()

    def close(self, linger: float | None = None) -> None:
        self.socket.close()
