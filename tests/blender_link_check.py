"""The live link's receive-and-apply path in Blender itself, run with Blender's Python (the ``bpy``
wheel, make blender). The test (tests/test_blender_link.py) serves the monitor's events; this
script installs the add-on's zip with Blender's own installer, enables it, connects through its
operator, applies every line with the add-on's own timer function (Blender in background runs no
timers: the script calls it) until every stream has ended, and prints one JSON object of what Blender holds.

    .venv-blender/bin/python tests/blender_link_check.py SPEC.json

SPEC: ``zip``, ``port``, ``timeout``; ``bind``: {stream: {"bvh": FILE, "scale": metres per unit,
"rename": {joint: bone name}, "root_bone": NAME}} to key a character armature (Blender's BVH
importer's, its bones renamed, a root bone added above them) instead of a generated rig;
``render``: a PNG of every key at once (Workbench); ``tick``: pump every ``tick`` s as the
add-on's timer does, timing each (else on each line's arrival); ``no_heads``: leave out the
bones' heads at each key (a long stream).
"""

import json
import sys
import time

import bpy
from mathutils import Vector


def render(path: str, out: dict) -> None:
    """Every key of every rig at once, rendered by Workbench to ``path``: an armature does not
    render, so each bone gets a bone-shaped mesh, copied where the bone is at each key."""
    scene = bpy.context.scene
    material = bpy.data.materials.new("key")
    material.diffuse_color = (0.85, 0.55, 0.2, 1.0)
    points = []
    for r in out["rigs"].values():
        obj = bpy.data.objects[r["object"]]
        shapes = {}
        for bone in obj.data.bones:
            n, w = bone.length, bone.length * 0.07
            mesh = bpy.data.meshes.new(bone.name)
            verts = [(0, 0, 0), (w, 0.15 * n, 0), (0, 0.15 * n, w), (-w, 0.15 * n, 0), (0, 0.15 * n, -w), (0, n, 0)]
            faces = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 1), (5, 2, 1), (5, 3, 2), (5, 4, 3), (5, 1, 4)]
            mesh.from_pydata(verts, [], faces)
            mesh.materials.append(material)
            shapes[bone.name] = mesh
        for f in r["frames"]:
            scene.frame_set(int(f), subframe=f - int(f))
            for name, mesh in shapes.items():
                copy = bpy.data.objects.new(f"{name}@{f:g}", mesh)
                copy.matrix_world = obj.matrix_world @ obj.pose.bones[name].matrix
                scene.collection.objects.link(copy)
                points.append(copy.matrix_world.translation.copy())
    lo = Vector([min(p[i] for p in points) for i in range(3)])
    hi = Vector([max(p[i] for p in points) for i in range(3)])
    centre, extent = (lo + hi) / 2, hi - lo
    along_x = extent.x >= extent.y  # look across the way the performer went, a little from above
    side = Vector((0.0, -1.0, 0.35) if along_x else (1.0, 0.0, 0.35)).normalized()
    width = max(extent.x if along_x else extent.y, extent.z * 2.2) * 1.08
    bpy.ops.mesh.primitive_plane_add(size=width * 2, location=(centre.x, centre.y, lo.z))
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    camera.data.type, camera.data.ortho_scale = "ORTHO", width
    camera.location = centre + side * width * 2
    camera.rotation_euler = (-side).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.world = bpy.data.worlds.new("sky")
    scene.world.color = (0.75, 0.8, 0.85)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "MATERIAL"
    scene.render.resolution_x, scene.render.resolution_y = 1200, 500
    scene.render.image_settings.color_mode, scene.render.image_settings.compression = "RGB", 100
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)


def resident_kb() -> int:
    with open("/proc/self/status") as f:
        return int(next(line for line in f if line.startswith("VmRSS:")).split()[1])


spec = json.loads(open(sys.argv[1]).read())
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.preferences.addon_install(filepath=spec["zip"], overwrite=True)
bpy.ops.preferences.addon_enable(module="kfm_live_link")
import kfm_live_link.ui as ui  # noqa: E402 - installed just now

scene = bpy.context.scene
session = ui.session()
for stream, how in spec.get("bind", {}).items():
    bpy.ops.import_anim.bvh(filepath=how["bvh"], global_scale=how["scale"], update_scene_fps=False)
    obj = bpy.context.view_layer.objects.active
    obj.animation_data_clear()
    obj.name = f"character for {stream}"
    for bone in obj.data.bones:
        bone.name = how["rename"].get(bone.name, bone.name)
    if how.get("root_bone"):  # a character's own root bone on the ground, above its hips, bound to nothing
        bpy.ops.object.mode_set(mode="EDIT")
        edit = obj.data.edit_bones
        tops = [b for b in edit if b.parent is None]
        root = edit.new(how["root_bone"])
        root.head, root.tail = (0.0, 0.0, 0.0), (0.0, 0.3, 0.0)
        for b in tops:
            b.parent = root
        bpy.ops.object.mode_set(mode="OBJECT")
    item = scene.kfm_live_link.streams.add()
    item.name = stream
    item.target = obj  # as a user picks it in the panel: bound through its update
scene.kfm_live_link.port = spec["port"]
bpy.ops.kfm.connect()
ended: set[str] = set()
deadline = time.monotonic() + spec["timeout"]
tick = spec.get("tick")  # as the add-on's timer: a pump every `tick` s, each one timed
ticks: list[float] = []
rss: list[tuple[int, int]] = []  # (keys, resident kB) every 1,000 ticks
while time.monotonic() < deadline:
    if tick:
        time.sleep(tick)
    else:
        session.link.wait(1.0)
    t0 = time.perf_counter()
    ui._tick()  # the add-on's own timer function: the session's pump, the panel's list of streams
    ticks.append(time.perf_counter() - t0)
    if tick and len(ticks) % 1000 == 1:
        rss.append((session.keys, resident_kb()))
    ended = {s for s, text in session.streams.items() if text.endswith("(ended)")}
    if session.rigs and ended >= set(session.rigs):
        break
    if not session.link.alive and not session.link.queued:
        break
rss.append((session.keys, resident_kb()))
status = session.status
bpy.ops.kfm.disconnect()
after = session.status

out = {"status": status, "after_disconnect": after, "streams": dict(session.streams), "errors": session.errors}
out["panel"] = [item.name for item in scene.kfm_live_link.streams]
out["markers"] = [(m.name, m.frame) for m in scene.timeline_markers]
out["fps"] = scene.render.fps / scene.render.fps_base
out["frame_start"] = scene.frame_start
out["applied"] = list(session.applied)
out["ticks"] = ticks if tick else []
out["rss_kb"] = rss
out["rigs"] = {}
for stream, rig in session.rigs.items():
    obj = rig.obj
    data = obj.animation_data
    bag = data.action.layers[0].strips[0].channelbag(data.action_slot)
    frames = sorted({k.co[0] for curve in bag.fcurves for k in curve.keyframe_points})
    joints = {name: j for name, j, _ in rig.bones if j is not None}
    heads = []
    for f in [] if spec.get("no_heads") else frames:
        scene.frame_set(int(f), subframe=f - int(f))
        m = obj.matrix_world
        heads.append({name: list(m @ obj.pose.bones[name].head) for name in joints})
    out["rigs"][stream] = {"object": obj.name, "frames": frames, "joints": joints, "heads": heads}
    out["rigs"][stream]["curves"] = len(rig.curves.curves)  # keyed straight into F-curves, not keyframe_insert
if spec.get("render") and out["rigs"]:
    render(spec["render"], out)
print("KFM-REPORT " + json.dumps(out))
