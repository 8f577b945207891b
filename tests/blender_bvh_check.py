"""Blender's own view of a BVH, run with Blender's Python (the ``bpy`` wheel, in its own venv):

    .venv-blender/bin/python tests/blender_bvh_check.py FILE.bvh FRAMES

Imports the file with Blender's BVH importer (``bpy.ops.import_anim.bvh``, its defaults: Y up in the
file, scale 1, the first frame at 1) and prints one JSON object: every bone's name, whether it has
children, and at each of the first FRAMES frames every bone's head in world space (the joint's
position) and, for a bone without children, its tail (the end site's), back in the file's Y-up axes.
"""

import json
import sys

import bpy

path, frames = sys.argv[1], int(sys.argv[2])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath=path)
arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
scene = bpy.context.scene
bones = list(arm.pose.bones)
heads, tails = [], []
for i in range(frames):
    scene.frame_set(1 + i)
    world = arm.matrix_world
    # Blender is Z up: its (x, y, z) is the file's (x, -z, y)
    h = [world @ b.head for b in bones]
    t = [world @ b.tail for b in bones]
    heads.append([[v.x, v.z, -v.y] for v in h])
    tails.append([[v.x, v.z, -v.y] for v in t])
print(
    json.dumps(
        {
            "names": [b.name for b in bones],
            "leaf": [not b.children for b in bones],
            "heads": heads,
            "tails": tails,
            "fps": scene.render.fps / scene.render.fps_base,
        }
    )
)
