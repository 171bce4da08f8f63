"""The Blender add-on end to end, run by Blender's Python (the ``bpy`` module of
``.venv-blender``) for tests/test_blender.py.

It installs the add-on's zip as an extension (``extensions.package_install_files``
into the ``user_default`` repository, enabling it; BLENDER_USER_RESOURCES points
Blender's user folders at a temporary folder), sets up the rig against the real
server at $BETWEENER_URL, uses the add-on's operators and writes what it
measured to $BETWEENER_REPORT (JSON). Half-way it prints ``STOP-SERVER`` and
waits for a line on stdin: the test stops the server meanwhile, and the last
check runs against no server. No timer event loop runs in a bpy module, so
jobs that no operator waits for (the graph-edit handler's) are applied with
the add-on's own ``client.wait_idle`` (the same pump its timer calls), and the
graph-edit check that the depsgraph handler schedules as a timer is called here.
"""

import json
import math
import os
import sys
import time
import traceback

import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Quaternion, Vector

URL, ZIP, REPORT = os.environ["BETWEENER_URL"], os.environ["BETWEENER_ZIP"], os.environ["BETWEENER_REPORT"]
MODE = os.environ.get("BETWEENER_SCENARIO", "full")  # or "no-editing-model": a server without one
FIRST, LAST = 1, 30
report: dict = {}


def install():
    bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default", enable_on_install=True)
    import addon_utils
    name = "bl_ext.user_default.betweener"
    loaded, enabled = addon_utils.check(name)
    report["addon"] = {"module": name, "loaded": bool(loaded), "enabled": bool(enabled)}
    assert enabled, f"{name} not enabled after install"
    return sys.modules[name]


def snapshot(obj) -> dict:
    """Every key of the action (frame, value, type) and the constraints mirror."""
    act = obj.animation_data.action
    keys = {f"{fc.data_path}[{fc.array_index}]": [(k.co.x, k.co.y, k.type) for k in fc.keyframe_points]
            for fc in act.fcurves}
    props = bpy.context.scene.betweener
    return {"keys": keys, "constraints": [(c.frame, c.joint, c.kind, c.value) for c in props.constraints]}


def angle(a, b) -> float:
    """The angle (radians) between two orientations, precise for small ones (no acos)."""
    d = a.rotation_difference(b)
    return 2 * math.atan2(Vector((d.x, d.y, d.z)).length, abs(d.w))


def joint_world(obj, bone: str, frame: int) -> Vector:
    bpy.context.scene.frame_set(frame)
    return obj.matrix_world @ obj.pose.bones[bone].head


def new_scene():
    scene = bpy.context.scene
    for obj in list(bpy.data.objects):  # the default cube, camera and light
        bpy.data.objects.remove(obj)
    scene.frame_start, scene.frame_end = FIRST, LAST
    scene.betweener.server_url = URL
    return scene


def without_editing_model():
    """The editing-mode toggle on a server that has no editing model: refused with the reason."""
    scene = new_scene()
    bpy.ops.betweener.setup(mode="CREATE")
    props = scene.betweener
    try:
        bpy.ops.betweener.editing(enable=True)
        error = None
    except RuntimeError as e:  # poll() failed, with its message
        error = str(e)
    report["editing"] = {"can_edit": props.can_edit, "poll": bpy.ops.betweener.editing.poll(), "error": error,
                         "keys": sum(len(fc.keyframe_points) for fc in props.armature.animation_data.action.fcurves)}


def as_character(addon):
    """Issue 19: Rigify's human metarig (made by the Rigify add-on that ships with Blender, 159 bones,
    an A-pose with rolled bones) bound as a character: every bone keyed, Blender's evaluation of the
    keys where the server's motion puts the bones, and a hand constraint met on its own bone."""
    scene = new_scene()
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    obj = bpy.context.active_object
    obj.location = (0.5, 0.2, 0.0)  # the armature's own transform applies on top
    bpy.ops.betweener.setup(mode="CHARACTER")
    props = scene.betweener
    server = addon.client.Server(URL)
    motion = server.get(f"/api/sessions/{props.session_id}/motion")
    err = 0.0
    for t in range(0, LAST - FIRST + 1, 5):
        scene.frame_set(FIRST + t)
        for j, bone in enumerate(motion["joints"]):
            want = addon.rig.world_point(obj, motion["positions"][t][j])
            err = max(err, (obj.matrix_world @ obj.pose.bones[bone].head - want).length)
    frame = 18
    before = joint_world(obj, "hand.L", frame)
    target = before + Vector((0.1, -0.25, 0.3))
    bpy.ops.betweener.set_position(bone="hand.L", frame=frame, location=target)
    after = joint_world(obj, "hand.L", frame)
    report["character"] = {"bones": len(obj.data.bones), "joints": len(motion["joints"]),
                           "fcurves": len(obj.animation_data.action.fcurves), "max_fk_error_m": err,
                           "moved_m": (target - before).length, "distance_m": (after - target).length,
                           "status": props.status}
    generated_rig(addon, obj)
    # a Mixamo-named armature as Blender's BVH importer makes it (Y-up cm file, bones rolled by the importer)
    bpy.ops.import_anim.bvh(filepath=os.environ["BETWEENER_MIXAMO"], global_scale=0.01)
    mixamo = bpy.context.active_object
    mixamo.animation_data_clear()
    bpy.ops.betweener.setup(mode="CHARACTER")
    before = joint_world(mixamo, "mixamorig:RightHand", 12)
    target = before + Vector((-0.1, -0.2, 0.2))
    bpy.ops.betweener.set_position(bone="mixamorig:RightHand", frame=12, location=target)
    report["mixamo"] = {"armature": props.armature.name, "bones": len(mixamo.data.bones), "status": props.status,
                        "distance_m": (joint_world(mixamo, "mixamorig:RightHand", 12) - target).length}


def deform_error(addon, rig, motion, frames) -> dict:
    """How far the generated rig's deform bones are from the server's motion over ``frames``
    (shot frames): the worst head of any DEF bone, and that of the middle of the neck (the one
    joint Rigify's bendy neck places by itself), in m."""
    scene = bpy.context.scene
    worst, neck, where = 0.0, 0.0, ""
    for t in frames:
        scene.frame_set(FIRST + t)
        for j, bone in enumerate(motion["joints"]):
            pb = rig.pose.bones.get(f"DEF-{bone}")
            if pb is not None:
                d = (rig.matrix_world @ pb.head - addon.rig.world_point(scene.betweener.armature, motion["positions"][t][j])).length
                if bone == "spine.005":
                    neck = max(neck, d)
                elif d > worst:
                    worst, where = d, f"{bone}@{t}"
    return {"max_def_error_m": worst, "worst": where, "neck_middle_error_m": neck}


def generated_rig(addon, metarig):
    """The rig Rigify generates from the metarig, bound as a character: the metarig becomes the
    character and the rig's FK controls are keyed to follow; its deform bones where the server's
    motion puts the joints, a hand constraint met on them, a pose set on its controls keyed by
    Key pose; then a rig with a tweak moved off its deform bone, refused."""
    scene, props = bpy.context.scene, bpy.context.scene.betweener
    # as an artist starts: a metarig fresh from Rigify, the rig generated from it, then bound
    bpy.ops.object.armature_human_metarig_add()
    metarig = bpy.context.active_object
    metarig.location = (0.5, 0.2, 0.0)
    started = time.perf_counter()
    bpy.ops.pose.rigify_generate()
    generate_s = time.perf_counter() - started
    rig = bpy.context.active_object
    rig.location = metarig.location  # Rigify places the rig at the world origin; it follows in world space
    bpy.ops.object.mode_set(mode="OBJECT")
    started = time.perf_counter()
    bpy.ops.betweener.setup(mode="CHARACTER")
    setup_s = time.perf_counter() - started
    server = addon.client.Server(URL)
    motion = server.get(f"/api/sessions/{props.session_id}/motion")
    keyed = sorted({fc.data_path.split('"')[1] for fc in rig.animation_data.action.fcurves})
    frames = list(range(0, LAST - FIRST + 1, 3))
    result = {"bound": props.armature.name, "metarig": metarig.name, "follows": props.control_rig.name if props.control_rig else None,
              "keyed_bones": keyed, "generate_s": generate_s, "setup_s": setup_s,
              "rig_fcurves": len(rig.animation_data.action.fcurves), "status": props.status,
              **deform_error(addon, rig, motion, frames)}
    frame = 18
    scene.frame_set(frame)
    before = rig.matrix_world @ rig.pose.bones["DEF-hand.L"].head
    target = before + Vector((0.15, -0.2, 0.25))
    bpy.ops.betweener.set_position(bone="hand.L", frame=frame, location=target)
    scene.frame_set(frame)
    result["hand_moved_m"] = (target - before).length
    result["hand_distance_m"] = (rig.matrix_world @ rig.pose.bones["DEF-hand.L"].head - target).length
    motion = server.get(f"/api/sessions/{props.session_id}/motion")
    result["after_drag"] = deform_error(addon, rig, motion, frames)
    # Key pose on a frame whose controls are as the bake left them changes nothing
    scene.frame_set(5)
    still = {b.name: rig.matrix_world @ b.head for b in rig.pose.bones if b.name.startswith("DEF-")}
    bpy.ops.betweener.key_pose()
    scene.frame_set(5)
    result["key_unchanged_m"] = max((rig.matrix_world @ rig.pose.bones[b].head - p).length for b, p in still.items())
    # a pose set on the controls (the left forearm bent, the head turned) keyed with Key pose
    frame = 10
    scene.frame_set(frame)
    unposed = rig.matrix_world @ rig.pose.bones["DEF-hand.L"].head
    rig.pose.bones["forearm_fk.L"].rotation_quaternion = Quaternion((1, 0, 0), 0.8) @ rig.pose.bones["forearm_fk.L"].rotation_quaternion
    rig.pose.bones["head"].rotation_quaternion = Quaternion((0, 0, 1), 0.5) @ rig.pose.bones["head"].rotation_quaternion
    bpy.context.view_layer.update()
    posed = {b: rig.matrix_world @ rig.pose.bones[b].head for b in ("DEF-hand.L", "DEF-spine.006", "DEF-forearm.L")}
    head_tail = rig.matrix_world @ rig.pose.bones["DEF-spine.006"].tail
    bpy.ops.betweener.key_pose()
    scene.frame_set(frame)
    result["key_pose_errors_m"] = {**{b: (rig.matrix_world @ rig.pose.bones[b].head - p).length for b, p in posed.items()},
                                   "DEF-spine.006 tail": (rig.matrix_world @ rig.pose.bones["DEF-spine.006"].tail - head_tail).length}
    result["key_pose_moved_m"] = (posed["DEF-hand.L"] - unposed).length
    result["status_after"] = props.status
    # a tweak built away from its deform bone, as Rigify builds them from a posed metarig: refused
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    rig.data.edit_bones["foot_tweak.L"].translate(Vector((0.0, 0.3, 0.0)))
    bpy.ops.object.mode_set(mode="OBJECT")
    try:
        bpy.ops.betweener.setup(mode="CHARACTER")
        result["refused"] = ""
    except RuntimeError as e:
        result["refused"] = str(e)
    report["generated_rig"] = result


def main():
    addon = install()
    if MODE == "no-editing-model":
        return without_editing_model()
    if MODE == "character":
        return as_character(addon)
    scene = new_scene()
    props = scene.betweener

    # ---- set-up: a new armature on the model's skeleton, the default shot baked --------
    bpy.ops.betweener.setup(mode="CREATE")
    obj = props.armature
    act = obj.animation_data.action
    shot = set(range(FIRST, LAST + 1))
    missing = {f"{fc.data_path}[{fc.array_index}]": sorted(shot - {round(k.co.x) for k in fc.keyframe_points})
               for fc in act.fcurves}
    types = {round(k.co.x): k.type for k in act.fcurves[0].keyframe_points}
    report["setup"] = {"bones": len(obj.data.bones), "fcurves": len(act.fcurves),
                       "frames": len(shot), "missing_keys": {k: v for k, v in missing.items() if v},
                       "first_last_types": [types[FIRST], types[LAST]],
                       "breakdowns": sum(t == "BREAKDOWN" for t in types.values())}

    # Blender's own evaluation of the baked keys against the server's forward kinematics
    server = addon.client.Server(URL)
    motion = server.get(f"/api/sessions/{props.session_id}/motion")
    joints = motion["joints"]
    err = 0.0
    for t in range(0, LAST - FIRST + 1, 3):
        scene.frame_set(FIRST + t)
        for j, bone in enumerate(joints):
            want = addon.rig.world_point(obj, motion["positions"][t][j])
            err = max(err, (obj.matrix_world @ obj.pose.bones[bone].head - want).length)
    report["setup"]["max_fk_error_m"] = err

    # ---- a fully keyed frame becomes a keyframe ---------------------------------------
    scene.frame_set(10)
    obj.pose.bones["Spine"].rotation_quaternion.rotate(
        Quaternion((0.0, 0.0, 1.0), 0.3))  # the artist poses the spine...
    posed = obj.pose.bones["Spine"].rotation_quaternion.copy()
    bpy.ops.betweener.key_pose()  # ...and keys the whole pose
    scene.frame_set(10)
    kept = angle(posed, obj.pose.bones["Spine"].rotation_quaternion)
    state = server.get(f"/api/sessions/{props.session_id}")
    report["full_key"] = {"pose_kept_angle_rad": kept, "server_keyframes": [k["frame"] for k in state["project"]["keyframes"]],
                          "type_at_10": next(k.type for k in act.fcurves[0].keyframe_points if round(k.co.x) == 10)}

    # ---- a position constraint through the operator -----------------------------------
    props.curve_bone_1, props.curve_bone_2, props.curve_bone_3, props.curve_bone_4 = \
        "Hand_L", "Hand_R", "Foot_L", "Head"
    frame = 18
    before = joint_world(obj, "Hand_L", frame)
    target = before + Vector((0.15, -0.30, 0.35))
    bpy.ops.betweener.set_position(bone="Hand_L", frame=frame, location=target)
    after = joint_world(obj, "Hand_L", frame)
    report["position"] = {"frame": frame, "moved_m": (target - before).length,
                          "distance_m": (after - target).length,
                          "listed": [(c.frame, c.joint, c.kind) for c in props.constraints]}

    # ---- moving a generated rotation key in the graph editor --------------------------
    bone, frame = "UpperArm_R", 24
    frames = addon.rig.frames_of(obj, props)
    j = joints.index(bone)
    before_pose = {f: addon.rig.read_pose(obj, props, f, frames)["rotations"][bone] for f in range(FIRST, LAST + 1)}
    fc = act.fcurves.find(f'pose.bones["{bone}"].rotation_quaternion', index=2)
    key = next(k for k in fc.keyframe_points if round(k.co.x) == frame)
    was = key.type
    original = addon.convert.quat(addon.rig.global_rotation(obj, props, frame, bone))
    if bpy.app.timers.is_registered(addon.check_graph_edits):  # scheduled by the bakes' own updates
        bpy.app.timers.unregister(addon.check_graph_edits)
    key.co.y += 0.3          # what dragging the key up in the graph editor does
    fc.update()
    wanted = addon.rig.global_rotation(obj, props, frame, bone)  # the orientation the artist now sees
    bpy.context.view_layer.update()  # the depsgraph update that the graph editor's edit sends
    scheduled = bpy.app.timers.is_registered(addon.check_graph_edits)
    if scheduled:  # no timer runs in a bpy module: run the one the handler registered
        bpy.app.timers.unregister(addon.check_graph_edits)
        addon.check_graph_edits()
    idle = addon.client.wait_idle()
    scene.frame_set(frame)
    m = obj.pose.bones[bone].matrix.to_3x3()  # Blender's evaluation of the new keys
    got = (addon.convert.C_INV @ m).to_quaternion() @ frames[j].post.inverted()
    missed = angle(got, addon.convert.quat(wanted))
    after_pose = {f: addon.rig.read_pose(obj, props, f, frames)["rotations"][bone] for f in range(FIRST, LAST + 1)}
    changed = [f for f in range(FIRST + 1, LAST) if f != frame and
               max(abs(a - b) for a, b in zip(before_pose[f], after_pose[f])) > 1e-4]
    state = server.get(f"/api/sessions/{props.session_id}")
    report["graph_edit"] = {"bone": bone, "frame": frame, "type_before": was, "scheduled": scheduled, "idle": idle,
                            "type_after": next(k.type for k in fc.keyframe_points if round(k.co.x) == frame),
                            "server_rotation_constraints": [(c["frame"], c["joint"]) for c in state["project"]["constraints"]
                                                            if "rotation" in c],
                            "edit_angle_rad": angle(original, addon.convert.quat(wanted)), "angle_rad": missed, "regenerated_frames": changed}

    # ---- the constraints panel: contact toggles and delete ------------------------------
    listed = lambda: sorted((c.frame, c.joint, c.kind) for c in props.constraints)
    scene.frame_set(6)
    bpy.ops.betweener.toggle_contact(joint="Foot_L")
    with_contact = listed()
    bpy.ops.betweener.toggle_contact(joint="Foot_L")
    without_contact = listed()
    index = next(i for i, c in enumerate(props.constraints) if c.kind == "rotation")
    bpy.ops.betweener.remove_constraint(index=index)
    report["panel"] = {"with_contact": with_contact, "without_contact": without_contact, "after_delete": listed(),
                       "type_after_delete": next(k.type for k in fc.keyframe_points if round(k.co.x) == frame)}

    # ---- what the viewport draws, seen through a camera, for the render -----------------
    scene.frame_set(14)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    center = sum((obj.matrix_world @ pb.head for pb in obj.pose.bones), Vector()) / len(obj.pose.bones)
    cam.location = center + Vector((3.6, -1.6, 1.0))
    cam.rotation_euler = (center - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.render.resolution_x, scene.render.resolution_y = 960, 640
    items = addon.curves.draw_list(obj, props, scene)
    bpy.context.view_layer.update()
    project = lambda p: list(world_to_camera_view(scene, cam, p))[:2]
    report["render"] = {
        "size": [960, 640], "frame": scene.frame_current,
        "lines": [[list(c), [project(p) for p in pts]] for c, pts in items["lines"]],
        "points": [[list(c), s, [project(p) for p in pts]] for c, s, pts in items["points"]],
        "labels": [[t, project(p)] for t, p in items["labels"]],
        "bones": [[project(obj.matrix_world @ pb.head), project(obj.matrix_world @ pb.tail)] for pb in obj.pose.bones],
    }

    # ---- editing mode: the toggle follows the server ----------------------------------
    report["editing"] = {"can_edit": props.can_edit, "poll": bpy.ops.betweener.editing.poll()}
    take = addon.operators.bvh_take(obj, props, scene)
    state = server.post(f"/api/sessions/{props.session_id}/takes?name=blender", take)
    report["editing"]["take_frames"] = state["takes"].get("blender")
    if props.can_edit:  # the action becomes the take the editing model keeps
        before = {f: [obj.matrix_world @ pb.head for pb in obj.pose.bones] for f in shot if not scene.frame_set(f)}
        bpy.ops.betweener.editing(enable=True)
        after = {f: [obj.matrix_world @ pb.head for pb in obj.pose.bones] for f in shot if not scene.frame_set(f)}
        drift = {f: max((a - b).length for a, b in zip(before[f], after[f])) for f in shot}
        target = joint_world(obj, "Hand_R", 12) + Vector((0.0, -0.2, 0.2))
        bpy.ops.betweener.set_position(bone="Hand_R", frame=12, location=target)
        report["editing"].update({
            "editing": props.editing, "ends_kept_m": max(drift[FIRST], drift[LAST]),
            "median_kept_m": sorted(drift.values())[len(drift) // 2],
            "constraint_distance_m": (joint_world(obj, "Hand_R", 12) - target).length})
        bpy.ops.betweener.editing(enable=False)
        report["editing"]["after_stop"] = props.editing

    # ---- binding another armature by bone names, one renamed bone mapped by hand ---------
    other = obj.copy()
    other.data = obj.data.copy()
    other.animation_data_clear()
    scene.collection.objects.link(other)
    for bone in other.data.bones:
        bone.name = "LeftHand" if bone.name == "Hand_L" else f"rig:{bone.name}"
    bpy.context.view_layer.objects.active = other
    bpy.ops.betweener.setup(mode="BIND")
    unmapped = props.status
    next(m for m in props.mapping if m.joint == "Hand_L").bone = "LeftHand"  # the mapping table's row
    bpy.ops.betweener.regenerate()
    motion = server.get(f"/api/sessions/{props.session_id}/motion")
    err = 0.0
    for t in range(0, LAST - FIRST + 1, 3):
        scene.frame_set(FIRST + t)
        for j, bone in enumerate(addon.rig.bone_names(props)):
            want = addon.rig.world_point(other, motion["positions"][t][j])
            err = max(err, (other.matrix_world @ other.pose.bones[bone].head - want).length)
    report["bind"] = {"status_before_mapping": unmapped, "armature": props.armature.name,
                      "keyed_frames": len({round(k.co.x) for k in other.animation_data.action.fcurves[0].keyframe_points}),
                      "max_fk_error_m": err}
    obj = other

    # ---- with the server stopped: one clear error, nothing changed ----------------------
    before = snapshot(obj)
    print("STOP-SERVER", flush=True)
    sys.stdin.readline()
    try:
        bpy.ops.betweener.set_position(bone="Hand_R", frame=12, location=(0.3, -0.4, 1.2))
        message = None
    except RuntimeError as e:  # an operator that reports an error raises it in a script
        message = str(e)
    report["server_stopped"] = {"error": message, "status": props.status, "unchanged": snapshot(obj) == before}


code = 1
try:
    main()
    code = 0
except BaseException:
    traceback.print_exc()
finally:
    with open(REPORT, "w") as f:
        json.dump(report, f, indent=1)
    import addon_utils
    addon_utils.disable("bl_ext.user_default.betweener")  # unregister (timers, handlers) before exit
# bpy as a module crashed (SIGSEGV) in its own teardown once Rigify was enabled; everything is written
sys.stdout.flush()
os._exit(code)
