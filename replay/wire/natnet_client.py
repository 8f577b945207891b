"""A NatNet client, sans-IO: skeletons from OptiTrack Motive (NatNet 3.0 to 4.2), the packets in
:mod:`replay.wire.natnet`.

:class:`NatNetDecoder` says what to send the server (connect until the server answers with its
NatNet version, the data descriptions until they come and again when Motive says its models
changed or a frame names a skeleton not described, a keep-alive each second), and turns what comes
back into the streams of :class:`~replay.wire.bodies.BodyStreams`. Each skeleton is
its own stream, named as Motive names it, its bones as Motive names them (the project's humanoid
map knows Motive's names: ``Hip``, ``Ab``, ``LUArm``, ...), their parents and offsets from the
description. Motive streams a skeleton's bones in local coordinates (each from its parent) or in
global ones (its streaming setting "Skeleton Coordinates"): which, the first frame says (local
bones sit at their offsets from the parent), and the line says which it took. Rigid bodies,
markers, assets, force plates and devices are skipped, said once each. The rate comes from the
frames' timestamps; their frame numbers number the frames, so a lost one is a gap.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from replay.wire import natnet as nn
from replay.wire.bodies import BodyDecoder
from replay.wire.messages import ProtocolError, Warn

__all__ = ["RETRY", "NatNetDecoder"]

#: Seconds between repeated requests (connect, descriptions) and keep-alives.
RETRY = 1.0


class _Skeleton:
    """A described skeleton: its bones in parents-first order, and where each bone id goes."""

    def __init__(self, d: nn.SkeletonDescription) -> None:
        ids = [b.id for b in d.bones]
        if len(set(ids)) != len(ids):
            raise ProtocolError(f"NatNet skeleton {d.name[:60]!r}: two bones with one id")
        by_id = {b.id: b for b in d.bones}
        if sum(b.parent not in by_id for b in d.bones) != 1:
            raise ProtocolError(
                f"NatNet skeleton {d.name[:60]!r}: expected one root bone (a parent not among its bones)"
            )
        order: list[int] = []
        placed: set[int] = set()
        pending = list(d.bones)
        while pending:  # parents first, whatever order Motive lists them in
            ready = [b for b in pending if b.parent not in by_id or b.parent in placed]
            if not ready:
                raise ProtocolError(f"NatNet skeleton {d.name[:60]!r}: its bones' parents form a loop")
            order += [b.id for b in ready]
            placed.update(b.id for b in ready)
            pending = [b for b in pending if b.id not in placed]
        index = {i: k for k, i in enumerate(order)}
        self.description = d
        self.names = tuple(by_id[i].name for i in order)
        self.parents = np.array([index.get(by_id[i].parent, -1) for i in order], dtype=np.intp)
        self.offsets = np.array([by_id[i].offset for i in order], dtype=np.float64)
        self.ids = np.array(sorted(order))
        self.slot = np.array([index[i] for i in sorted(order)])  # sorted id k -> its row
        self.coordinates: str | None = None  # "local" or "global", from the first frame


class NatNetDecoder(BodyDecoder):
    """Sans-IO NatNet client: :meth:`requests` (what to send the server now), :meth:`feed` (what
    came: a datagram from the server) and :meth:`tick` as every decoder's; ``fps`` fixes the rate."""

    system = "NatNet"

    def __init__(self, fps: float | None = None, warn: Warn | None = None) -> None:
        super().__init__(fps, warn)
        self.version: tuple[int, int] | None = None
        self.skeletons: dict[int, _Skeleton] = {}
        self.described = False
        self.want_model = True
        self._sent: dict[int, float] = {}
        self.early = 0  # frames before the server info, which says their layout
        self.undescribed: dict[int, int] = {}  # skeleton id -> its frames before its description

    def requests(self, now: float) -> list[bytes]:
        """The packets to send the server's command port now."""
        out = []

        def due(kind: int) -> bool:
            if now - self._sent.get(kind, -1e9) < RETRY:
                return False
            self._sent[kind] = now
            return True

        if self.version is None:
            if due(nn.NAT_CONNECT):
                out.append(nn.request(nn.NAT_CONNECT, "Ping"))
        elif self.want_model and due(nn.NAT_REQUEST_MODELDEF):
            out.append(nn.request(nn.NAT_REQUEST_MODELDEF))
        if due(nn.NAT_KEEPALIVE):
            out.append(nn.request(nn.NAT_KEEPALIVE))
        return out

    def datagram(self, data: bytes, sender: Any, arrival: float) -> None:
        """One packet from the server (``sender``). ProtocolError when it is malformed: nothing of it is used."""
        kind, payload = nn.read_packet(data)
        if kind == nn.NAT_SERVERINFO:
            info = nn.decode_server_info(payload)
            version = (info.natnet_version[0], info.natnet_version[1])
            if not (3, 0) <= version <= (4, 2):
                raise ProtocolError(f"NatNet {version[0]}.{version[1]} from {info.application[:40]!r}: 3.0 to 4.2 only")
            if self.version != version:
                app = ".".join(map(str, info.app_version))
                self.warn(f"NatNet: {info.application} {app}, NatNet {version[0]}.{version[1]}")
                if self.early:
                    self.warn(f"NatNet: {self.early} frame(s) came before the server's version: not read")
                    self.early = 0
            self.version = version
            self._sent.pop(nn.NAT_REQUEST_MODELDEF, None)  # ask for the descriptions at once
        elif kind == nn.NAT_MODELDEF:
            if self.version is None:
                return
            self._model(payload, arrival)
        elif kind == nn.NAT_FRAMEOFDATA:
            if self.version is None:
                self.early += 1
                return
            self._frame(nn.decode_frame(payload, self.version), arrival)
        elif kind in (nn.NAT_RESPONSE, nn.NAT_MESSAGESTRING, nn.NAT_UNRECOGNIZED_REQUEST, nn.NAT_KEEPALIVE):
            return
        else:
            raise ProtocolError(f"NatNet: unknown message id {kind}")

    def _model(self, payload, arrival: float) -> None:
        assert self.version is not None
        descriptions, others = nn.decode_model(payload, self.version)
        for what in sorted(others):
            self._once(f"NatNet: {what} are described, and skipped: only skeletons are followed")
        skeletons = {d.id: _Skeleton(d) for d in descriptions}
        for ident, s in skeletons.items():
            old = self.skeletons.get(ident)
            if old is not None and old.description == s.description:
                skeletons[ident] = old
                continue
            self.bodies.body(ident, s.description.name or f"skeleton-{ident}", s.names, s.parents, s.offsets, arrival)
        self.skeletons = skeletons
        for ident, n in sorted(self.undescribed.items()):
            what = f"skeleton {skeletons[ident].description.name!r}" if ident in skeletons else f"skeleton id {ident}"
            self.warn(f"NatNet: {n} frame(s) of {what} came before its description: not read")
        self.undescribed = {i: n for i, n in self.undescribed.items() if i not in skeletons}
        if not skeletons:
            self._once("NatNet: Motive describes no skeleton: nothing to follow (is a skeleton asset streamed?)")
        self.described, self.want_model = True, False

    def _frame(self, frame: nn.FrameOfData, arrival: float) -> None:
        for what in sorted(frame.others):
            self._once(f"NatNet: frames hold {what}: skipped, only skeletons are followed")
        if frame.models_changed:
            self.want_model = True
        for data in frame.skeletons:
            s = self.skeletons.get(data.id)
            if s is None:
                self.want_model = True
                if data.id in self.undescribed or len(self.undescribed) < 64:
                    self.undescribed[data.id] = self.undescribed.get(data.id, 0) + 1
                continue
            ids = np.sort(data.bones["id"] & 0xFFFF)
            if len(ids) != len(s.ids) or not np.array_equal(ids, s.ids):
                self.want_model = True
                raise ProtocolError(
                    f"NatNet skeleton {s.description.name[:60]!r}: a frame of {len(ids)} bones, not the "
                    f"{len(s.ids)} described"
                )
            order = np.argsort(data.bones["id"] & 0xFFFF, kind="stable")
            rows = s.slot
            pos = np.empty((len(rows), 3))
            rot = np.empty((len(rows), 4))
            pos[rows] = data.bones["pos"][order]
            rot[rows] = data.bones["rot"][order]
            if s.coordinates is None:
                child = s.parents >= 0
                near = np.abs(pos[child] - s.offsets[child]).max(initial=0.0) < 0.01
                s.coordinates = "local" if near else "global"
                self.warn(f"NatNet skeleton {s.description.name!r}: bones in {s.coordinates} coordinates")
            if s.coordinates == "local":
                self.bodies.local(data.id, pos, rot, arrival, frame.timestamp, frame.frame)
            else:
                self.bodies.world(data.id, pos, rot, arrival, frame.timestamp, frame.frame)

    def frames_in(self, data: bytes) -> int:
        return int(data[:2] == bytes([nn.NAT_FRAMEOFDATA, 0]))
