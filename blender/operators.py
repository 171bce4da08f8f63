"""Operators that talk to the server: set-up, regenerate, constraints, editing mode.

Each operator reads what it needs from the scene on the main thread, hands
the network part to client.py's worker and applies the answer on the main
thread. From the UI (``invoke``) it runs modally and reports when the answer
comes; from a script (``execute``) it waits, pumping on the main thread,
since no event loop runs there. A failed call changes nothing and reports
its message (for an unreachable server: the command that starts one).
Frames are Blender frames in the UI and shot frames (``frame - frame_start``)
on the wire.
"""

from __future__ import annotations

import json
import math

import bpy
from mathutils import Quaternion

from . import client, curves, rig, rigify

WAITING = "waiting for the server..."
TAKE = "blender"      # the name of the action uploaded for editing mode
KEY_TOLERANCE = 1e-5  # keyed values go through float32 F-curves: this much is "the same pose"


# ---- the shot's state as the server sees it ---------------------------------------

def server(props) -> client.Server:
    return client.Server(props.server_url)


def session_path(props, tail: str = "") -> str:
    if not props.session_id:
        raise ValueError("session: not set up (press Set up in the Betweener panel)")
    return f"/api/sessions/{props.session_id}{tail}"


def apply_state(props, scene, state: dict) -> None:
    """Mirror the session state (constraints, editing mode) into the scene's properties."""
    props.can_edit = bool(state["can_edit"])
    props.editing = state["editing"] or ""
    props.constraints.clear()
    for c in state["project"]["constraints"]:
        kind = next(k for k in ("position", "rotation", "contact") if k in c)
        item = props.constraints.add()
        item.frame, item.joint, item.kind = scene.frame_start + c["frame"], c["joint"], kind
        item.value = json.dumps(c[kind]) if kind != "contact" else ("on" if c[kind] else "off")


def fetch(srv: client.Server, path: str, joints: list[str], state: dict | None = None) -> dict:
    """The session's state (unless given), its motion and the curves of ``joints``."""
    return {"state": state if state is not None else srv.get(path),
            "motion": srv.get(path + "/motion"),
            "curves": srv.get(path + "/curves?joints=" + ",".join(joints)) if joints else {}}


def apply_result(result: dict) -> None:
    """Bake an answer of :func:`fetch` into the armature and refresh the curves. It runs when the
    answer comes, so it reads ``bpy.context`` then (an operator's context is gone by that time)."""
    context = bpy.context
    scene, props = context.scene, context.scene.betweener
    obj = props.armature
    state = result["state"]
    apply_state(props, scene, state)
    keyframes = [k["frame"] for k in state["project"]["keyframes"]]
    rotation = {(c["frame"], c["joint"]) for c in state["project"]["constraints"] if "rotation" in c}
    rig.bake(obj, props, scene, result["motion"], keyframes, rotation)
    if props.control_rig is not None:
        rigify.follow(props.control_rig, obj, scene)
    curves.store(obj, result["curves"])
    for area in context.screen.areas if context.screen else ():
        area.tag_redraw()


class ServerOperator:
    """Mixin: subclasses define ``plan(context) -> (work(server), apply(result) -> next job | None)``;
    ``plan`` raises ValueError for what the artist must fix first."""

    _job: client.Job | None = None
    _timer = None

    def submit(self, context) -> client.Job | None:
        try:
            work, apply = self.plan(context)
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return None
        props = context.scene.betweener
        props.status = WAITING
        return client.submit(client.Job(server(props), work, apply))

    def finish(self, context, job: client.Job) -> set[str]:
        props = context.scene.betweener
        if job.error is not None:
            props.status = job.error
            self.report({"ERROR"}, job.error)
            return {"CANCELLED"}
        if props.status == WAITING:
            props.status = ""
        elif props.status:  # what the answer left for the artist to do (a bone to map)
            self.report({"WARNING"}, props.status)
        return {"FINISHED"}

    def execute(self, context):
        job = self.submit(context)
        if job is None:
            return {"CANCELLED"}
        client.wait(job)
        while job.error is None and job.next is not None:
            job = client.wait(job.next)
        return self.finish(context, job)

    def invoke(self, context, event):
        self._job = self.submit(context)
        if self._job is None:
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(client.PUMP_INTERVAL_S, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER" or not self._job.done.is_set():
            return {"PASS_THROUGH"}
        if self._job.error is None and self._job.next is not None:
            self._job = self._job.next
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        return self.finish(context, self._job)


def regenerate_plan(context, edits=()):
    """The plan that makes the server's shot the scene's and bakes the answer: the shot's length,
    the keyframes (the action's fully keyed frames; without an action, the server's stay), the
    generated keys the artist moved (as rotation constraints), then ``edits``: (method, path
    under the session, body) calls such as a new constraint."""
    scene, props = context.scene, context.scene.betweener
    obj = props.armature
    if obj is None or obj.type != "ARMATURE":
        raise ValueError("armature: none is set up (press Set up in the Betweener panel)")
    path, frames = session_path(props), rig.shot_frames(scene)
    poses = None
    if obj.animation_data and obj.animation_data.action:
        bone_frames = rig.frames_of(obj, props)
        poses = {f: rig.read_pose(obj, props, scene.frame_start + f, bone_frames)
                 for f in rig.keyed_frames(obj, props, scene)}
    moved = [(f, joint, rig.global_rotation(obj, props, scene.frame_start + f, joint))
             for f, joint in rig.moved_keys(obj, props, scene) if 0 < f < frames - 1 and f not in (poses or ())]
    joints = curves.chosen_joints(props)

    def work(srv: client.Server) -> dict:
        state = srv.get(path)
        if state["project"]["frames"] != frames and not state["editing"]:
            state = srv.put(path + "/frames", {"frames": frames})
        if poses is not None:
            have = {k["frame"]: k for k in state["project"]["keyframes"]}
            for f in sorted(set(have) - set(poses)):
                state = srv.delete(f"{path}/keyframes/{f}")
            for f, pose in poses.items():
                if f not in have or not _same_pose(have[f], pose):
                    state = srv.put(f"{path}/keyframes/{f}", pose)
        for f, joint, rotation in moved:
            state = srv.put(path + "/constraints", {"frame": f, "joint": joint, "rotation": rotation})
        for method, tail, body in edits:
            state = srv.call(method, path + tail, body)
        return fetch(srv, path, joints, state)

    return work, apply_result


def _same_pose(a: dict, b: dict) -> bool:
    """Whether two request keyframes hold the same pose (q and -q are one rotation: a bake keeps
    quaternions in one hemisphere so that the graph editor shows no flips)."""
    if a["rotations"].keys() != b["rotations"].keys():
        return False
    if any(abs(x - y) > KEY_TOLERANCE for x, y in zip(a["root_position"], b["root_position"])):
        return False
    return all(min(max(abs(x - y) for x, y in zip(p, q)), max(abs(x + y) for x, y in zip(p, q))) <= KEY_TOLERANCE
               for p, q in ((a["rotations"][j], b["rotations"][j]) for j in a["rotations"]))


class BETWEENER_OT_setup(ServerOperator, bpy.types.Operator):
    """Start a session on the server and create the model's armature, bind the selected one by
    bone names, or bind any humanoid armature as a character"""

    bl_idname = "betweener.setup"
    bl_label = "Set up"
    bl_options = {"UNDO"}  # no redo panel: redoing would run execute, which waits for the server

    mode: bpy.props.EnumProperty(items=[("CREATE", "Create armature", "A new armature on the model's skeleton"),
                                        ("BIND", "Bind selected", "Bind the active armature by bone names"),
                                        ("CHARACTER", "Bind as character",
                                         "Bind the active armature, any humanoid skeleton, as a character: the "
                                         "server maps the model's joints onto its bones and animates them all "
                                         "(a rig Rigify generated: through its metarig, and its FK controls "
                                         "are keyed to follow)")],
                                 default="CREATE")

    def plan(self, context):
        mode, target = self.mode, context.active_object
        if mode != "CREATE" and (target is None or target.type != "ARMATURE"):
            raise ValueError("armature: select the armature to bind first")
        control_name = ""
        if mode == "CHARACTER" and rigify.is_generated(target):  # animated through its metarig
            control_name, target = target.name, rigify.metarig_of(target)
        target_name = target.name if mode != "CREATE" else ""
        frames = rig.shot_frames(context.scene)
        # a character: the armature's rest pose as a BVH in its own space (Z up, meters)
        character = ({"source": target_name[:64], "bvh": rig.armature_bvh(target), "unit": 1.0, "up": "z"}
                     if mode == "CHARACTER" else None)

        def work(srv: client.Server) -> dict:
            if character is None:
                return {"info": srv.get("/api/info"), "state": srv.post("/api/sessions", {"frames": frames})}
            state = srv.post("/api/sessions", {"frames": frames, "character": character})
            return {"info": srv.get(f"/api/sessions/{state['id']}/info"), "state": state}

        def apply(result: dict):
            context = bpy.context  # the operator's own is gone by the time the answer comes
            scene, props = context.scene, context.scene.betweener
            info, state = result["info"], result["state"]
            props.skeleton_json = json.dumps(info)
            props.session_id = state["id"]
            first = state["project"]["keyframes"][0]  # a new shot starts in the model's neutral pose
            # the pose the armature's rest shows: the model's neutral pose, or a character's own rest
            rest = info["character"]["rest"] if "character" in info else first
            props.rest_json = json.dumps({"root_position": rest["root_position"], "rotations": rest["rotations"]})
            scene.render.fps, scene.render.fps_base = round(info["fps"]), 1.0
            props.control_rig = bpy.data.objects[control_name] if control_name else None
            if mode == "CREATE":
                obj = rig.create_armature(context, props)
            elif mode == "CHARACTER":  # its joints are its bones
                obj = bpy.data.objects[target_name]
                props.rest_pose = "NEUTRAL"
                rig.bind(obj, props)
            else:
                obj = bpy.data.objects[target_name]
                unmapped = rig.bind(obj, props)
                if unmapped:  # the artist completes the table in the panel, then regenerates
                    props.status = f"mapping: no bone found for {', '.join(unmapped)}"
                    return None
            rig.forget(obj)
            work2, apply2 = regenerate_plan(context)
            return client.submit(client.Job(server(props), work2, apply2))

        return work, apply


class BETWEENER_OT_regenerate(ServerOperator, bpy.types.Operator):
    """Send the shot (frame range, keyed poses, moved generated keys) and bake the generated motion"""

    bl_idname = "betweener.regenerate"
    bl_label = "Regenerate"
    bl_options = {"UNDO"}

    def plan(self, context):
        return regenerate_plan(context)


class BETWEENER_OT_key_pose(ServerOperator, bpy.types.Operator):
    """Key the whole pose at the current frame as a keyframe of the shot (every mapped bone, typed
    KEYFRAME), and regenerate"""

    bl_idname = "betweener.key_pose"
    bl_label = "Key pose"
    bl_options = {"UNDO"}

    def plan(self, context):
        scene, props = context.scene, context.scene.betweener
        obj = props.armature
        if obj is None:
            raise ValueError("armature: none is set up (press Set up in the Betweener panel)")
        if props.control_rig is not None:  # the pose the artist set on the generated rig's controls
            rigify.pull(props.control_rig, obj)
        # re-keying over a generated key keeps its BREAKDOWN type in Blender, so the type is set here
        rig.key_pose(obj, props, scene.frame_current)
        return regenerate_plan(context)


def _joint_of(props, bone: str) -> str:
    for m in props.mapping:
        if m.bone == bone or m.joint == bone:
            return m.joint
    raise ValueError(f"bone: '{bone}' is not mapped to a joint of the model")


class BETWEENER_OT_set_position(ServerOperator, bpy.types.Operator):
    """Constrain a bone's head to a world-space location at a frame, and regenerate"""

    bl_idname = "betweener.set_position"
    bl_label = "Set position constraint"
    bl_options = {"UNDO"}

    bone: bpy.props.StringProperty(name="Bone")
    frame: bpy.props.IntProperty(name="Frame", description="Blender frame")
    location: bpy.props.FloatVectorProperty(name="Location", subtype="TRANSLATION", size=3)

    def plan(self, context):
        props = context.scene.betweener
        body = {"frame": self.frame - context.scene.frame_start, "joint": _joint_of(props, self.bone),
                "position": rig.from_world(props.armature, self.location)}
        return regenerate_plan(context, [("PUT", "/constraints", body)])


class BETWEENER_OT_remove_constraint(ServerOperator, bpy.types.Operator):
    """Delete this constraint and regenerate"""

    bl_idname = "betweener.remove_constraint"
    bl_label = "Delete constraint"
    bl_options = {"UNDO"}

    index: bpy.props.IntProperty()

    def plan(self, context):
        props = context.scene.betweener
        if not 0 <= self.index < len(props.constraints):
            raise ValueError(f"index: no constraint {self.index}")
        c = props.constraints[self.index]
        frame = c.frame - context.scene.frame_start
        return regenerate_plan(context, [("DELETE", f"/constraints/{c.kind}/{frame}/{c.joint}", None)])


class BETWEENER_OT_toggle_contact(ServerOperator, bpy.types.Operator):
    """Plant this foot at the current frame (a contact constraint), or remove its contact"""

    bl_idname = "betweener.toggle_contact"
    bl_label = "Toggle contact"
    bl_options = {"UNDO"}

    joint: bpy.props.StringProperty()

    def plan(self, context):
        scene, props = context.scene, context.scene.betweener
        frame = scene.frame_current - scene.frame_start
        on = any(c.kind == "contact" and c.joint == self.joint and c.frame == scene.frame_current
                 for c in props.constraints)
        edit = (("DELETE", f"/constraints/contact/{frame}/{self.joint}", None) if on else
                ("PUT", "/constraints", {"frame": frame, "joint": self.joint, "contact": True}))
        return regenerate_plan(context, [edit])


class BETWEENER_OT_editing(ServerOperator, bpy.types.Operator):
    """Editing mode: the current action becomes the take that the editing model keeps while it
    meets new constraints (off: back to plain inbetweening, keys and constraints stay)"""

    bl_idname = "betweener.editing"
    bl_label = "Editing mode"
    bl_options = {"UNDO"}

    enable: bpy.props.BoolProperty(default=True)

    @classmethod
    def poll(cls, context):
        props = context.scene.betweener
        if not props.can_edit:
            cls.poll_message_set("the server has no editing model (SKEL-Betweener*) loaded")
            return False
        return props.armature is not None

    def plan(self, context):
        scene, props = context.scene, context.scene.betweener
        if not self.enable:
            return regenerate_plan(context, [("DELETE", "/editing", None)])
        # after the action's own keys are sent, so that the take is what the artist sees
        return regenerate_plan(context, [("POST", f"/takes?name={TAKE}", bvh_take(props.armature, props, scene)),
                                         ("POST", "/editing", {"take": TAKE})])


def bvh_take(obj, props, scene) -> str:
    """The action over the shot as BVH text (centimeters, ZXY channels) on the model's skeleton,
    the format ``POST /takes`` reads."""
    info = rig.skeleton(props)
    joints, parents, offsets = info["joints"], info["parents"], info["offsets"]
    bone_frames = rig.frames_of(obj, props)
    lines = ["HIERARCHY"]

    def joint_block(j: int, depth: int) -> None:
        pad = "\t" * depth
        lines.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {joints[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET " + " ".join(f"{v * 100:.6f}" for v in offsets[j]))
        channels = "Xposition Yposition Zposition " if parents[j] < 0 else ""
        lines.append(f"{pad}\tCHANNELS {6 if parents[j] < 0 else 3} {channels}Zrotation Xrotation Yrotation")
        children = [c for c, p in enumerate(parents) if p == j]
        for c in children:
            joint_block(c, depth + 1)
        if not children:
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET 0.0 0.0 0.0", f"{pad}\t}}"])
        lines.append(pad + "}")

    joint_block(0, 0)
    order = _depth_first(parents)
    frames = rig.shot_frames(scene)
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {1 / info['fps']:.8f}"]
    for t in range(frames):
        pose = rig.read_pose(obj, props, scene.frame_start + t, bone_frames)
        row = [v * 100 for v in pose["root_position"]]
        for j in order:
            # BVH "Zrotation Xrotation Yrotation" is R = Rz Rx Ry: Blender's Euler order 'YXZ'
            e = Quaternion(pose["rotations"][joints[j]]).to_euler("YXZ")
            row += [math.degrees(e.z), math.degrees(e.x), math.degrees(e.y)]
        lines.append(" ".join(f"{v:.6f}" for v in row))
    return "\n".join(lines) + "\n"


def _depth_first(parents: list[int]) -> list[int]:
    """Joint indices in the order the BVH hierarchy above writes them (children by index)."""
    out: list[int] = []

    def visit(j: int) -> None:
        out.append(j)
        for c, p in enumerate(parents):
            if p == j:
                visit(c)

    visit(0)
    return out


classes = (BETWEENER_OT_setup, BETWEENER_OT_regenerate, BETWEENER_OT_key_pose, BETWEENER_OT_set_position,
           BETWEENER_OT_remove_constraint, BETWEENER_OT_toggle_contact, BETWEENER_OT_editing)
