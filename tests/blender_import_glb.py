"""Run in .venv-blender's bpy by web/tests/editor.test.mjs: import the editor's GLB into an empty
Blender scene and print, as JSON, what came in (armatures, their bones, meshes skinned to them,
the action's frame range), which the browser test asserts on."""

import json
import os
import sys

import bpy

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=sys.argv[1])
armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
skinned = [o for o in bpy.data.objects if o.type == "MESH"
           and any(m.type == "ARMATURE" and m.object in armatures for m in o.modifiers)]
action = armatures[0].animation_data.action if armatures and armatures[0].animation_data else None
print(json.dumps({"armatures": len(armatures), "bones": len(armatures[0].data.bones) if armatures else 0,
                  "skinned_meshes": len(skinned), "frame_range": list(action.frame_range) if action else None}))
sys.stdout.flush()
# bpy 4.2 as a module crashed (SIGSEGV) in its own teardown after a glTF import; nothing is left to
# save, so the process ends here
os._exit(0)
