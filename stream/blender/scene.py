"""The live link's Blender side: what each line the monitor sends does to the scene. Main thread
only (a timer calls :meth:`Session.pump`); ``bpy`` and ``mathutils``, no other package.

- ``skeleton``: the stream's rig: an armature built in Blender's axes as Blender's BVH importer
  places one (each joint a bone from its position to its children's, Y up turned to Z up, in
  metres), or the user's own armature bound to the stream, its bones found by the humanoid bone
  names (:mod:`replay.bonenames`); a stream whose frames carry no rotations gets an empty per joint.
- ``keyframe``: a key on every bone at the scene frame of the key's stream time (frame_start +
  time x the scene's rate): its rotation from the event's ``pose_rotations`` (a quaternion, kept
  continuous with the bone's last key), the root's location (every bone's when the stream's bones
  do not keep their offsets); the empties' locations.
- ``candidate``: a timeline marker at its frame, gone when a keyframe confirms it or it is retracted.
- ``end``: the stream's rig stays, keyed.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import bpy
from mathutils import Matrix, Quaternion, Vector

try:  # in the add-on's zip the names ship beside this module; in the repository they are replay's
    from . import bonenames  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover - the repository's layout
    from replay import bonenames

from .link import Link

__all__ = ["Session", "to_blender"]


def to_blender(p, scale: float = 1.0) -> Vector:
    """A right-handed Y-up point as Blender's Z-up one: (x, y, z) -> (x, -z, y), times ``scale``."""
    return Vector((p[0], -p[2], p[1])) * scale


def quat_to_blender(q) -> Quaternion:
    """A scalar-last Y-up quaternion (x, y, z, w) as Blender's (w, x, y, z) in Z-up axes."""
    return Quaternion((q[3], q[0], -q[2], q[1]))


def _world_rotations(parents, local) -> list[Quaternion]:
    """Each joint's world rotation (Blender's axes) from the local ones, parents first."""
    out: list[Quaternion] = []
    for j, q in enumerate(local):
        r = quat_to_blender(q)
        out.append(r if parents[j] < 0 else out[parents[j]] @ r)
    return out


def _parents_first(bones) -> list:
    """An armature's bones, every parent before its children (depth first from each root)."""
    out: list = []
    stack = [b for b in reversed(bones) if b.parent is None]
    while stack:
        bone = stack.pop()
        out.append(bone)
        stack.extend(reversed(bone.children))
    return out


class Curves:
    """The F-curves a rig keys, made once per channel, each key added without Blender's per-key
    recalculation of the whole curve (``FAST``: a curve of n keys otherwise costs O(n) per key in
    handles alone); :meth:`finish` sorts them and sets their handles (at a stream's end, at a
    disconnect). Blender older than 4.4 has no ``fcurve_ensure_for_datablock``: its own
    ``keyframe_insert`` is used there."""

    def __init__(self) -> None:
        self.curves: dict[tuple[int, str, int], Any] = {}
        self.dirty: set[tuple[int, str, int]] = set()

    def key(self, owner, path: str, values, frame: float, group: str = "") -> None:
        """Key ``owner``'s property ``path`` (a pose bone's or an object's) at ``frame``: ``values``."""
        holder = owner.id_data  # the object whose action holds the curves
        if holder.animation_data is None:
            holder.animation_data_create()
        action = holder.animation_data.action
        if action is None:
            action = holder.animation_data.action = bpy.data.actions.new(f"{holder.name} keys")
        if not hasattr(action, "fcurve_ensure_for_datablock"):  # pragma: no cover - Blender < 4.4
            setattr(owner, path, values)
            owner.keyframe_insert(path, frame=frame, group=group or None)
            return
        full = owner.path_from_id(path)
        for index, value in enumerate(values):
            key = (holder.as_pointer(), full, index)
            curve = self.curves.get(key)
            if curve is None:
                curve = action.fcurve_ensure_for_datablock(holder, full, index=index, group_name=group or holder.name)
                self.curves[key] = curve
            curve.keyframe_points.insert(frame, float(value), options={"FAST"})
            self.dirty.add(key)

    def finish(self) -> None:
        for key in self.dirty:
            try:
                self.curves[key].update()
            except ReferenceError:  # the user deleted the object
                pass
        self.dirty.clear()


class Rig:
    """A stream's target: ``bones`` (pose bone name, its joint or None, its parent bone's index or
    -1), parents first, each bone's rest matrix in armature space and from its parent's, and how
    its heads are placed."""

    def __init__(self, doc: dict, obj, joints: dict[str, int], generated: bool) -> None:
        self.doc, self.obj, self.generated = doc, obj, generated
        self.scale = float(doc["metres_per_unit"])
        self.parents = doc["parents"]
        self.empties: list = []
        self.bones: list[tuple[str, int | None, int]] = []
        self.rest: list[Matrix] = []
        self.relative: list[Matrix] = []  # rest, from the parent bone's rest
        self.placed: list[bool] = []  # its head keyed where its joint is
        self.last: dict[str, Quaternion] = {}
        self.curves = Curves()
        if obj is None:
            return
        # every bone's head where its joint is in a generated rig whose bones may leave their
        # offsets; else the topmost bound bones' alone (a character keeps its own proportions)
        heads = generated and not doc.get("offsets_fixed", True)
        index: dict[str, int] = {}
        bound_above: list[bool] = []  # it, or a bone above it, has a joint
        for bone in _parents_first(obj.data.bones):
            up = index[bone.parent.name] if bone.parent is not None else -1
            index[bone.name] = len(self.bones)
            joint = joints.get(bone.name)
            self.bones.append((bone.name, joint, up))
            rest = bone.matrix_local.copy()
            self.rest.append(rest)
            self.relative.append(rest if up < 0 else self.rest[up].inverted() @ rest)
            above = up >= 0 and bound_above[up]
            self.placed.append(joint is not None and (heads or not above))
            bound_above.append(joint is not None or above)

    def key(self, event: dict, frame: float) -> None:
        pose = event["pose"]
        if self.empties:
            for j, empty in enumerate(self.empties):
                self.curves.key(empty, "location", to_blender(pose[j], self.scale), frame)
            return
        rotations = event.get("pose_rotations")
        if rotations is None or self.obj is None:
            return
        world = _world_rotations(self.parents, rotations)
        to_armature = self.obj.matrix_world.inverted()
        m3 = self.obj.matrix_world.to_3x3()
        m3_inverse = m3.inverted()
        posed: list[Matrix] = []  # each bone's posed matrix in armature space
        for k, (name, joint, up) in enumerate(self.bones):
            relative = self.relative[k]
            carried = relative if up < 0 else posed[up] @ relative  # where the parent takes it
            if joint is None:
                posed.append(carried)
                continue
            place = self.placed[k]
            head = to_armature @ to_blender(pose[joint], self.scale) if place else carried.translation
            # the joint turned from its rest by its world rotation: the bone turns the same, from its own rest
            turn = m3_inverse @ world[joint].to_matrix() @ m3
            target = Matrix.Translation(head) @ (turn @ self.rest[k].to_3x3()).to_4x4()
            posed.append(target)
            basis = relative.inverted() @ (target if up < 0 else posed[up].inverted() @ target)
            pb = self.obj.pose.bones[name]
            if pb.rotation_mode != "QUATERNION":
                pb.rotation_mode = "QUATERNION"
            q = basis.to_quaternion()
            last = self.last.get(name)
            if last is not None and last.dot(q) < 0:
                q.negate()  # the short way from the last key
            self.last[name] = q.copy()
            self.curves.key(pb, "rotation_quaternion", q, frame, name)
            if place:
                self.curves.key(pb, "location", basis.translation, frame, name)


def build_armature(doc: dict, collection) -> tuple[Any, dict[str, int]]:
    """An armature for a stream's skeleton, as Blender's BVH importer places one; its bones' joints."""
    names, parents, offsets = doc["names"], doc["parents"], doc["offsets"]
    end_site = doc.get("end_site") or [False] * len(names)
    scale = float(doc["metres_per_unit"])
    rest: list[Vector] = []
    for j, offset in enumerate(offsets):
        at = to_blender(offset, scale)
        rest.append(at if parents[j] < 0 else rest[parents[j]] + at)
    children: list[list[int]] = [[] for _ in names]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    data = bpy.data.armatures.new(f"{doc['stream']} rig")
    obj = bpy.data.objects.new(doc["stream"], data)
    collection.objects.link(obj)
    view_layer = bpy.context.view_layer
    previous = view_layer.objects.active
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    edit = data.edit_bones
    made: dict[int, object] = {}
    for j, name in enumerate(names):
        if end_site[j]:
            continue
        bone = edit.new(name)
        bone.head = rest[j]
        ends = [rest[c] for c in children[j]]
        tail = sum(ends, Vector()) / len(ends) if ends else None
        if tail is None or (tail - rest[j]).length < 1e-4:
            up = rest[j] - rest[parents[j]] if parents[j] >= 0 else Vector((0.0, 0.0, 1.0))
            length = max(up.length * 0.3, 0.02)
            tail = rest[j] + (up.normalized() if up.length > 1e-6 else Vector((0.0, 0.0, 1.0))) * length
        bone.tail = tail
        if parents[j] >= 0 and parents[j] in made:
            bone.parent = made[parents[j]]
        made[j] = bone
    bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = previous
    return obj, {names[j]: j for j in made}


def bind_armature(doc: dict, obj) -> dict[str, int]:
    """The bones of the user's armature ``obj`` that stand for the stream's joints: a bone named as a
    joint is that joint; the others, where both name the same humanoid bone (the stream's by the
    monitor's bone map, ``humanoid``; the armature's by :func:`bonenames.by_names`)."""
    names = tuple(b.name for b in obj.data.bones)
    joint = {name: j for j, name in enumerate(doc["names"])}
    out = {name: joint[name] for name in names if name in joint}
    joint_of = {bone: joint[name] for name, bone in doc.get("humanoid", {}).items()}
    found: dict[str, int] = {}
    bonenames.by_names(names, found)
    taken = set(out.values())
    for bone, k in found.items():
        j = joint_of.get(bone)
        if j is not None and names[k] not in out and j not in taken:
            out[names[k]] = j
            taken.add(j)
    return out


class Session:
    """The live link in a scene: a :class:`Link` while connected, a rig per stream (kept across
    connections: a reconnect that hears the same skeleton keys the same rig), a marker per open
    candidate. ``bound``: stream name -> the user's armature to key instead of a generated one."""

    def __init__(self) -> None:
        self.link: Link | None = None
        self.rigs: dict[str, Rig] = {}
        self.streams: dict[str, str] = {}  # stream -> what the panel says of it
        self.markers: dict[tuple[str, int, int], Any] = {}  # (stream, instance, id) -> marker
        self.bound: dict[str, Any] = {}  # stream -> a bpy armature object
        self.match_fps = True  # the scene's rate from the first stream's
        self.keys = 0
        self.errors = 0
        self.last_error = ""
        #: (stream, seq, when) of the last 10,000 keys applied, ``time.perf_counter`` seconds
        self.applied: deque[tuple[str, int, float]] = deque(maxlen=10_000)

    def connect(self, host: str, port: int) -> None:
        self.disconnect()
        self.link = Link(host, port)

    def disconnect(self) -> None:
        if self.link is not None:
            self.link.stop()
        for rig in self.rigs.values():
            rig.curves.finish()

    @property
    def status(self) -> str:
        link = self.link
        if link is None:
            return "not connected"
        extra = f", {link.bad} bad lines" if link.bad else ""
        extra += f", {link.dropped} events dropped" if link.dropped else ""
        extra += f", {self.errors} errors (last: {self.last_error})" if self.errors else ""
        return f"{link.status}: {len(self.rigs)} streams, {self.keys} keys{extra}"

    def pump(self, scene, limit: int = 5000) -> int:
        """Apply what the link has read (up to ``limit`` lines); how many. A line that fails is
        counted and said in the status, never raised: Blender keeps working."""
        if self.link is None:
            return 0
        lines = self.link.take(limit)
        for _, doc in lines:
            try:
                self._apply(scene, doc)
            except Exception as e:  # noqa: BLE001 - a bad line must not stop the timer or Blender
                self.errors += 1
                self.last_error = f"{doc.get('type')} of {doc.get('stream')!r}: {e}"[:200]
            else:
                if doc["type"] == "keyframe":
                    self.applied.append((doc["stream"], doc["seq"], time.perf_counter()))
        return len(lines)

    def rebind(self, scene, stream: str, obj) -> None:
        """Key ``obj`` (an armature, or None: a generated rig) for ``stream`` from its next key on."""
        if obj is None:
            self.bound.pop(stream, None)
        else:
            self.bound[stream] = obj
        rig = self.rigs.pop(stream, None)
        if rig is not None:
            rig.curves.finish()  # the keys it has stay, finished
            self._rig(scene, rig.doc)

    def _frame(self, scene, seconds: float) -> float:
        return scene.frame_start + float(seconds) * scene.render.fps / scene.render.fps_base

    def _apply(self, scene, doc: dict) -> None:
        kind, stream = doc["type"], doc["stream"]
        if kind == "skeleton":
            self._rig(scene, doc)
        elif kind == "keyframe":
            rig = self.rigs.get(stream)
            if rig is None:
                return
            rig.key(doc, self._frame(scene, doc["time"]))
            self.keys += 1
            if doc.get("candidate") is not None:
                self._unmark(scene, (stream, doc["instance"], int(doc["candidate"])))
        elif kind == "candidate":
            key = (stream, doc["instance"], int(doc["id"]))
            self._unmark(scene, key)  # a candidate that moved: its marker moves
            frame = round(self._frame(scene, doc["time"]))
            self.markers[key] = scene.timeline_markers.new(f"{stream} #{key[2]}?", frame=frame)
        elif kind == "retract":
            self._unmark(scene, (stream, doc["instance"], int(doc["id"])))
        elif kind == "end":
            if stream in self.rigs:
                self.rigs[stream].curves.finish()
            for key in [k for k in self.markers if k[0] == stream]:
                self._unmark(scene, key)
            if stream in self.streams:
                self.streams[stream] = self.streams[stream].split(" (ended)")[0] + " (ended)"

    def _unmark(self, scene, key: tuple[str, int, int]) -> None:
        marker = self.markers.pop(key, None)
        if marker is not None:
            try:
                scene.timeline_markers.remove(marker)
            except (ReferenceError, RuntimeError):  # the user deleted it already
                pass

    def _rig(self, scene, doc: dict) -> None:
        stream = doc["stream"]
        old = self.rigs.get(stream)
        if old is not None and old.doc.get("skeleton_id") == doc.get("skeleton_id"):
            old.doc = doc
            self.streams[stream] = self.streams.get(stream, "").split(" (ended)")[0]
            return
        if self.match_fps and not self.rigs:
            scene.render.fps = max(1, round(doc["fps"]))
            scene.render.fps_base = scene.render.fps / float(doc["fps"])
        if old is not None:
            old.curves.finish()
        target = self.bound.get(stream)
        collection = scene.collection
        if target is not None:
            rig = Rig(doc, target, bind_armature(doc, target), generated=False)
            n = sum(b[1] is not None for b in rig.bones)
            self.streams[stream] = f"bound to {target.name}: {n} of its {len(rig.bones)} bones"
        elif not doc.get("rotations"):
            rig = Rig(doc, None, {}, generated=True)
            for name in doc["names"]:
                empty = bpy.data.objects.new(f"{stream}:{name}", None)
                empty.empty_display_size = 0.03
                collection.objects.link(empty)
                rig.empties.append(empty)
            self.streams[stream] = "positions only (its sender sends no rotations): keyed as empties"
        else:
            obj, joints = build_armature(doc, collection)
            rig = Rig(doc, obj, joints, generated=True)
            self.streams[stream] = f"{obj.name}: {len(joints)} bones at {doc['fps']:g} fps"
        self.rigs[stream] = rig
