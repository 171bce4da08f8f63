"""Dragging points of the neural motion curves (curves.py draws them).

``BETWEENER_OT_drag_points`` is a modal tool: press on a point and drag it to
create or move a position constraint there; the motion regenerates while
dragging (one undo step on the server per drag).
"""

from __future__ import annotations

import itertools

import bpy
from bpy_extras import view3d_utils
from mathutils import Vector

from . import client, curves, operators, rig

PICK_PX = 14  # how near the mouse a point must be to grab it

_drag_ids = itertools.count(1)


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
        props = context.scene.betweener
        for joint, frame, p in curves.draw_list(props.armature, props, context.scene)["pickable"]:
            xy = view3d_utils.location_3d_to_region_2d(region, rv3d, p)
            if xy is not None and (xy - mouse).length < best_d:
                best, best_d = (joint, frame, p.copy()), (xy - mouse).length
        return best

    def _undo(self, context) -> None:
        props = context.scene.betweener
        path, joints = operators.session_path(props), curves.chosen_joints(props)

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
        path, joints = operators.session_path(props), curves.chosen_joints(props)

        def work(srv: client.Server) -> dict:
            return operators.fetch(srv, path, joints, srv.put(path + "/constraints", body))

        client.submit(client.Job(operators.server(props), work, operators.apply_result,
                                 failed=self._failed, coalesce=None if final else "drag"))
