"""Write the character fixtures of tests/test_character.py with Blender (bpy), headless.

    .venv-blender/bin/python scripts/character_fixtures.py tests/data

- ``rigify_metarig.json``: Rigify's human metarig (Blender's own add-on) as Blender builds
  it: every bone's name, parent, head, tail, roll and rest matrix (armature space: Z up,
  meters, facing -Y).
- ``rigify_metarig_zup_in.bvh``: the same armature through Blender's own BVH exporter,
  scaled to inches; Blender writes its Z-up armature space, so the file is Z up.
- ``mixamo_tpose.bvh``: an armature with Mixamo's bone names and hierarchy
  (``mixamorig:Hips`` ... fingers, ``HeadTop_End``, ``LeftToe_End``), its joints placed on
  the metarig's, arms turned into a T-pose, written Y up in centimeters (as Mixamo's are) by
  Blender's BVH exporter.
- ``mixamo_skinned.glb``: the same skeleton as Mixamo's files come into Blender (bones in
  centimeters under an armature object scaled 0.01 and turned a quarter about X), with a box
  around each bone skinned to it, through Blender's own glTF exporter.

Nothing here runs in the package or the tests: the files are committed (licences in
docs/characters.md).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import bpy
from mathutils import Vector

INCH = 0.0254


def metarig():
    """A new scene holding only Rigify's human metarig; returns the armature object."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    return bpy.context.active_object


def bone_table(ob) -> list[dict]:
    """The armature's bones (parents before children, as Blender lists them)."""
    bpy.ops.object.mode_set(mode="EDIT")
    rolls = {b.name: b.roll for b in ob.data.edit_bones}
    bpy.ops.object.mode_set(mode="OBJECT")
    return [{"name": b.name, "parent": b.parent.name if b.parent else None,
             "head": [round(v, 6) for v in b.head_local], "tail": [round(v, 6) for v in b.tail_local],
             "roll": round(rolls[b.name], 6), "connected": b.use_connect,
             "matrix_local": [[round(v, 6) for v in row] for row in b.matrix_local]}
            for b in ob.data.bones]


def export_bvh(ob, path: Path, scale: float) -> None:
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    bpy.context.scene.frame_start = bpy.context.scene.frame_end = 1
    bpy.ops.export_anim.bvh(filepath=str(path), global_scale=scale, frame_start=1, frame_end=1,
                            rotate_mode="NATIVE")


# Mixamo's names for the metarig's joints: (Mixamo bone, metarig bone, "head" or "tail" of it)
_SPINE = [("Hips", "spine", "head"), ("Spine", "spine.001", "head"), ("Spine1", "spine.002", "head"),
          ("Spine2", "spine.003", "head"), ("Neck", "spine.004", "head"), ("Head", "spine.006", "head"),
          ("HeadTop_End", "spine.006", "tail")]
_FINGERS = [("Thumb", "thumb"), ("Index", "f_index"), ("Middle", "f_middle"), ("Ring", "f_ring"),
            ("Pinky", "f_pinky")]


def _side(side: str, s: str) -> list[tuple[str, str, str, str]]:
    """(Mixamo bone, its parent, metarig bone, head/tail) for one side ("Left", "L")."""
    rows = [(f"{side}Shoulder", "Spine2", f"shoulder.{s}", "head"),
            (f"{side}Arm", f"{side}Shoulder", f"upper_arm.{s}", "head"),
            (f"{side}ForeArm", f"{side}Arm", f"forearm.{s}", "head"),
            (f"{side}Hand", f"{side}ForeArm", f"hand.{s}", "head")]
    for mixamo, rig in _FINGERS:
        parent = f"{side}Hand"
        for k in range(1, 5):
            bone, end = (f"{rig}.0{k}.{s}", "head") if k < 4 else (f"{rig}.03.{s}", "tail")
            rows.append((f"{side}Hand{mixamo}{k}", parent, bone, end))
            parent = f"{side}Hand{mixamo}{k}"
    rows += [(f"{side}UpLeg", "Hips", f"thigh.{s}", "head"), (f"{side}Leg", f"{side}UpLeg", f"shin.{s}", "head"),
             (f"{side}Foot", f"{side}Leg", f"foot.{s}", "head"),
             (f"{side}ToeBase", f"{side}Foot", f"toe.{s}", "head"),
             (f"{side}Toe_End", f"{side}ToeBase", f"toe.{s}", "tail")]
    return rows


def mixamo_joints(table: list[dict]) -> list[tuple[str, str | None, Vector]]:
    """(name, parent, position in Y-up meters) of the Mixamo skeleton, arms in a T-pose."""
    bones = {b["name"]: b for b in table}
    rows = [(m, None if i == 0 else "mixamorig:" + _SPINE[i - 1][0], bone, end)
            for i, (m, bone, end) in enumerate(_SPINE)]
    rows = [(f"mixamorig:{m}", p, bone, end) for m, p, bone, end in rows]
    for side, s in (("Left", "L"), ("Right", "R")):
        rows += [(f"mixamorig:{m}", f"mixamorig:{p}", bone, end) for m, p, bone, end in _side(side, s)]
    points = {m: Vector(bones[bone][end]) for m, _, bone, end in rows}
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        shoulder = points[f"mixamorig:{side}Arm"]
        reach = points[f"mixamorig:{side}Hand"] - shoulder
        turn = reach.rotation_difference(Vector((sign, 0.0, 0.0))).to_matrix()
        for m in points:
            if m.startswith(f"mixamorig:{side}") and not any(w in m for w in ("Shoulder", "UpLeg", "Leg", "Foot", "Toe")):
                points[m] = shoulder + turn @ (points[m] - shoulder)
    # Blender's Z up, facing -Y -> Mixamo's Y up, facing +Z: (x, y, z) -> (x, z, -y)
    return [(m, p, Vector((points[m].x, points[m].z, -points[m].y))) for m, p, _, _ in rows]


def mixamo_armature(joints) -> object:
    """An armature with one bone per Mixamo joint (head on the joint, tail on its first child)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    data = bpy.data.armatures.new("mixamo")
    ob = bpy.data.objects.new("mixamo", data)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    first_child = {}
    for name, parent, _ in joints:
        first_child.setdefault(parent, name)
    where = {name: pos for name, _, pos in joints}
    for name, parent, pos in joints:
        bone = data.edit_bones.new(name)
        bone.head = pos
        child = first_child.get(name)
        bone.tail = where[child] if child else pos + (pos - where[parent]) * 0.5
        if (bone.tail - bone.head).length < 1e-4:
            bone.tail = bone.head + Vector((0.0, 0.02, 0.0))
        if parent:
            bone.parent = data.edit_bones[parent]
    bpy.ops.object.mode_set(mode="OBJECT")
    return ob


def skinned_glb(joints, path: Path) -> None:
    """The Mixamo skeleton as a skinned GLB (module docstring): boxes 3 cm wide from each bone's
    head to its tail, every vertex weighted 1 to its bone."""
    ob = mixamo_armature([(name, parent, pos * 100.0) for name, parent, pos in joints])
    ob.scale, ob.rotation_euler = (0.01, 0.01, 0.01), (math.pi / 2, 0.0, 0.0)
    verts, faces, owners = [], [], []
    for b in ob.data.bones:
        head, tail = b.head_local, b.tail_local
        axis = (tail - head).normalized()
        u = axis.orthogonal().normalized() * 1.5
        v = axis.cross(u).normalized() * 1.5
        k = len(verts)
        verts += [end + su * u + sv * v for end in (head, tail) for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        faces += [(k, k + 1, k + 2, k + 3), (k + 7, k + 6, k + 5, k + 4)]
        faces += [(k + i, k + 4 + i, k + 4 + (i + 1) % 4, k + (i + 1) % 4) for i in range(4)]
        owners.append(b.name)
    mesh = bpy.data.meshes.new("body")
    mesh.from_pydata([tuple(p) for p in verts], [], faces)
    body = bpy.data.objects.new("body", mesh)
    bpy.context.scene.collection.objects.link(body)
    body.parent = ob
    for i, name in enumerate(owners):
        body.vertex_groups.new(name=name).add(list(range(8 * i, 8 * i + 8)), 1.0, "REPLACE")
    body.modifiers.new("armature", "ARMATURE").object = ob
    bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB", export_animations=False, export_yup=True)


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    ob = metarig()
    table = bone_table(ob)
    meta = {"format": "betweener.armature/1",
            "source": f"Blender {bpy.app.version_string}, Rigify human metarig (bpy.ops.object.armature_human_metarig_add)",
            "axes": "Blender armature space: Z up, meters, the character facing -Y", "bones": table}
    (out / "rigify_metarig.json").write_text(json.dumps(meta, indent=1) + "\n")
    export_bvh(ob, out / "rigify_metarig_zup_in.bvh", 1.0 / INCH)
    joints = mixamo_joints(table)
    export_bvh(mixamo_armature(joints), out / "mixamo_tpose.bvh", 100.0)
    skinned_glb(joints, out / "mixamo_skinned.glb")
    print(f"wrote {out}: {len(table)} metarig bones")


if __name__ == "__main__":
    main(Path(sys.argv[sys.argv.index("--") + 1] if "--" in sys.argv else sys.argv[1]))
