"""Neural motion curves in the 3D viewport, and dragging their points.

For up to four chosen bones the generated trajectory (the server's
``/curves``: global joint positions per shot frame) is drawn in world space
as a line with a point per frame: generated points blue, constrained ones
(any position, rotation or contact constraint on that joint and frame)
orange, the current frame's larger and white, with frame numbers beside the
points. :func:`draw_list` computes what is drawn; the ``SpaceView3D`` draw
handlers (gpu for the 3D part, blf for the numbers) only render it, so a
headless render can use the same list. ``BETWEENER_OT_drag_points`` is a
modal tool: press on a point and drag it to create or move a position
constraint there; the motion regenerates while dragging (one undo step on
the server per drag).
"""

from __future__ import annotations

import itertools

import blf
import bpy
import gpu
from bpy_extras import view3d_utils
from gpu_extras.batch import batch_for_shader
from mathutils import Vector

from . import client, operators, rig

GENERATED = (0.30, 0.75, 1.00, 1.0)
CONSTRAINED = (1.00, 0.55, 0.10, 1.0)
CURRENT = (1.00, 1.00, 1.00, 1.0)
LINE = (0.30, 0.75, 1.00, 0.5)
POINT_SIZE, CURRENT_SIZE = 6.0, 11.0
PICK_PX = 14  # how near the mouse a point must be to grab it
MAX_CURVES = 4

_curves: dict[str, dict] = {}  # armature name -> {joint: curve} (the server's last answer)
_drag_ids = itertools.count(1)
_handlers: list = []


def store(obj, curves: dict) -> None:
    _curves[obj.name] = curves


def chosen_joints(props) -> list[str]:
    """The joints of the (up to four) bones chosen in the panel, in order, without repeats."""
    by_bone = {m.bone: m.joint for m in props.mapping}
    out = []
    for bone in (props.curve_bone_1, props.curve_bone_2, props.curve_bone_3, props.curve_bone_4):
        joint = by_bone.get(bone)
        if joint and joint not in out:
            out.append(joint)
    return out[:MAX_CURVES]


def draw_list(obj, props, scene) -> dict:
    """What the viewport draws, in world space: ``lines`` [(colour, [Vector])], ``points``
    [(colour, size, [Vector])] and ``labels`` [(text, Vector)]; each point is also listed in
    ``pickable`` as (joint, shot frame, Vector) for the drag tool."""
    out = {"lines": [], "points": [], "labels": [], "pickable": []}
    curves = _curves.get(obj.name, {}) if obj is not None else {}
    now = scene.frame_current - scene.frame_start
    every = max(1, props.label_every)
    for joint in chosen_joints(props):
        curve = curves.get(joint)
        if curve is None:
            continue
        pts = [rig.world_point(obj, p) for p in curve["positions"]]
        fixed = {f for frames in curve["constrained"].values() for f in frames}
        out["lines"].append((LINE, pts))
        out["points"].append((GENERATED, POINT_SIZE, [p for f, p in enumerate(pts) if f not in fixed]))
        out["points"].append((CONSTRAINED, POINT_SIZE, [p for f, p in enumerate(pts) if f in fixed]))
        if 0 <= now < len(pts):
            out["points"].append((CURRENT, CURRENT_SIZE, [pts[now]]))
        for f, p in enumerate(pts):
            out["pickable"].append((joint, f, p))
            if f % every == 0 or f in fixed or f == now:
                out["labels"].append((str(scene.frame_start + f), p))
    return out


def _draw_3d() -> None:
    props = bpy.context.scene.betweener
    if not props.show_curves or props.armature is None:
        return
    items = draw_list(props.armature, props, bpy.context.scene)
    shader = gpu.shader.from_builtin("UNIFORM_COLOR")
    gpu.state.blend_set("ALPHA")
    gpu.state.depth_test_set("NONE")  # curves stay visible through the character
    gpu.state.line_width_set(2.0)
    for colour, pts in items["lines"]:
        batch = batch_for_shader(shader, "LINE_STRIP", {"pos": pts})
        shader.uniform_float("color", colour)
        batch.draw(shader)
    for colour, size, pts in items["points"]:
        if pts:
            gpu.state.point_size_set(size)
            batch = batch_for_shader(shader, "POINTS", {"pos": pts})
            shader.uniform_float("color", colour)
            batch.draw(shader)
    gpu.state.line_width_set(1.0)
    gpu.state.point_size_set(1.0)
    gpu.state.blend_set("NONE")


def _draw_2d() -> None:
    context = bpy.context
    props = context.scene.betweener
    if not props.show_curves or props.armature is None:
        return
    font = 0
    blf.size(font, 11)
    blf.color(font, 0.9, 0.9, 0.9, 0.9)
    for text, p in draw_list(props.armature, props, context.scene)["labels"]:
        xy = view3d_utils.location_3d_to_region_2d(context.region, context.region_data, p)
        if xy is not None:
            blf.position(font, xy.x + 6, xy.y + 4, 0)
            blf.draw(font, text)


def add_handlers() -> None:
    _handlers.append(bpy.types.SpaceView3D.draw_handler_add(_draw_3d, (), "WINDOW", "POST_VIEW"))
    _handlers.append(bpy.types.SpaceView3D.draw_handler_add(_draw_2d, (), "WINDOW", "POST_PIXEL"))


def remove_handlers() -> None:
    while _handlers:
        bpy.types.SpaceView3D.draw_handler_remove(_handlers.pop(), "WINDOW")


class BETWEENER_OT_drag_points(bpy.types.Operator):
    """Drag points of the neural motion curves: press on a point and move it to constrain that
    bone there at that frame (Esc or right-click while dragging undoes the drag; otherwise
    it ends the tool)"""

    bl_idname = "betweener.drag_points"
    bl_label = "Drag curve points"

    _grab = None  # (joint, shot frame, world point where it was grabbed)
    _drag = ""
    _moved = False  # a press without a move constrains nothing
    _region = None  # the 3D view's main region and its view (the button that starts the tool is
    _view = None    # in the sidebar, whose region is not the one drawn in)

    @classmethod
    def poll(cls, context):
        return (context.area is not None and context.area.type == "VIEW_3D"
                and context.scene.betweener.armature is not None)

    def invoke(self, context, event):
        self._region = next(r for r in context.area.regions if r.type == "WINDOW")
        self._view = context.area.spaces.active.region_3d
        context.window_manager.modal_handler_add(self)
        context.workspace.status_text_set("Betweener: drag a curve point; Esc or right-click to finish")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type in {"ESC", "RIGHTMOUSE"} and self._grab is None:
            context.workspace.status_text_set(None)
            return {"FINISHED"}
        mouse = Vector((event.mouse_x - self._region.x, event.mouse_y - self._region.y))
        if event.type == "LEFTMOUSE" and event.value == "PRESS":
            self._grab = self._pick(context, mouse)
            if self._grab is None:
                return {"PASS_THROUGH"}
            self._drag, self._moved = f"blender-drag-{next(_drag_ids)}", False
            return {"RUNNING_MODAL"}
        if self._grab is None:
            return {"PASS_THROUGH"}
        if event.type in {"ESC", "RIGHTMOUSE"} and event.value == "PRESS":
            if self._moved:
                self._undo(context)  # the whole drag is one undo step on the server
            self._grab = None
        elif event.type == "MOUSEMOVE":
            self._moved = True
            self._send(context, mouse, final=False)
        elif event.type == "LEFTMOUSE" and event.value == "RELEASE":
            if self._moved:
                self._send(context, mouse, final=True)
            self._grab = None
        return {"RUNNING_MODAL"}

    def _pick(self, context, mouse: Vector):
        region, rv3d = self._region, self._view
        if not (0 <= mouse.x < region.width and 0 <= mouse.y < region.height):
            return None
        best, best_d = None, PICK_PX
        for joint, frame, p in draw_list(context.scene.betweener.armature, context.scene.betweener,
                                         context.scene)["pickable"]:
            xy = view3d_utils.location_3d_to_region_2d(region, rv3d, p)
            if xy is not None and (xy - mouse).length < best_d:
                best, best_d = (joint, frame, p.copy()), (xy - mouse).length
        return best

    def _undo(self, context) -> None:
        props = context.scene.betweener
        path, joints = operators.session_path(props), chosen_joints(props)

        def work(srv: client.Server) -> dict:
            return operators.fetch(srv, path, joints, srv.post(path + "/undo"))

        client.submit(client.Job(operators.server(props), work, operators.apply_result, failed=self._failed))

    def _failed(self, message: str) -> None:
        bpy.context.scene.betweener.status = message
        self.report({"ERROR"}, message)

    def _send(self, context, mouse: Vector, final: bool) -> None:
        """Constrain the grabbed joint to the point under the mouse at the grabbed depth; while
        dragging only the newest position is sent (the job coalesces)."""
        joint, frame, depth = self._grab
        props = context.scene.betweener
        world = view3d_utils.region_2d_to_location_3d(self._region, self._view, mouse, depth)
        body = {"frame": frame, "joint": joint, "position": rig.from_world(props.armature, world),
                "drag": self._drag}
        path, joints = operators.session_path(props), chosen_joints(props)

        def work(srv: client.Server) -> dict:
            return operators.fetch(srv, path, joints, srv.put(path + "/constraints", body))

        client.submit(client.Job(operators.server(props), work, operators.apply_result,
                                 failed=self._failed, coalesce=None if final else "drag"))
