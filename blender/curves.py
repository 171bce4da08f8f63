"""Neural motion curves in the 3D viewport.

For up to four chosen bones the generated trajectory (the server's
``/curves``: global joint positions per shot frame) is drawn in world space
as a line with a point per frame: generated points blue, constrained ones
(any position, rotation or contact constraint on that joint and frame)
orange, the current frame's larger and white, with frame numbers beside the
points. :func:`draw_list` computes what is drawn; the ``SpaceView3D`` draw
handlers (gpu for the 3D part, blf for the numbers) only render it, so a
headless render can use the same list, and drag.py picks points from it.
"""

from __future__ import annotations

import blf
import bpy
import gpu
from bpy_extras import view3d_utils
from gpu_extras.batch import batch_for_shader

from . import rig

GENERATED = (0.30, 0.75, 1.00, 1.0)
CONSTRAINED = (1.00, 0.55, 0.10, 1.0)
CURRENT = (1.00, 1.00, 1.00, 1.0)
LINE = (0.30, 0.75, 1.00, 0.5)
POINT_SIZE, CURRENT_SIZE = 6.0, 11.0
MAX_CURVES = 4

_curves: dict[str, dict] = {}  # armature name -> {joint: curve} (the server's last answer)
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
