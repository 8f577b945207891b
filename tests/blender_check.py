"""Blender's own view of a keyed glTF, run with Blender's Python (the ``bpy`` wheel, in its own venv:
bpy pins an older numpy than this project uses).

    .venv-blender/bin/python tests/blender_check.py FILE.glb FPS FRAMES

Imports the file with Blender's glTF importer and prints one JSON object: the scene's frame rate,
the keyframe times (in Blender frames) of every animated object's action (Blender 5's layered
actions: layer, strip, channel bag), and the world position of every joint (every empty: the bone
shapes import as meshes) at each of the original FRAMES frames at FPS, back in glTF's Y-up axes.
"""

import json
import sys

import bpy

path, fps, frames = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
scene = bpy.context.scene
scene_fps = scene.render.fps / scene.render.fps_base
keys = {}
for obj in bpy.data.objects:
    data = obj.animation_data
    if data is None or data.action is None:
        continue
    bag = data.action.layers[0].strips[0].channelbag(data.action_slot)
    keys[obj.name] = sorted({round(k.co[0], 6) for curve in bag.fcurves for k in curve.keyframe_points})
joints = [obj for obj in bpy.data.objects if obj.type == "EMPTY"]
positions = []
for i in range(frames):
    f = i / fps * scene_fps
    scene.frame_set(int(f), subframe=f - int(f))
    # Blender is Z up: its (x, y, z) is glTF's (x, -z, y)
    positions.append(
        [[o.matrix_world.translation.x, o.matrix_world.translation.z, -o.matrix_world.translation.y] for o in joints]
    )
print(json.dumps({"scene_fps": scene_fps, "keys": keys, "names": [o.name for o in joints], "positions": positions}))
