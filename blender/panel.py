"""The scene's Betweener settings and the sidebar panel (View3D > Sidebar > Betweener).

``Scene.betweener`` holds the server's address, the session, the skeleton
(``/api/info``), the bone mapping table, the chosen curve bones and a mirror
of the session's constraints (shown without a network call; refreshed by
every answer).
"""

from __future__ import annotations

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, IntProperty, PointerProperty,
                       StringProperty)

from . import curves, rig


class BetweenerBone(bpy.types.PropertyGroup):
    """One row of the mapping table: a joint of the model and the armature's bone for it."""

    joint: StringProperty(name="Joint")
    bone: StringProperty(name="Bone")


class BetweenerConstraint(bpy.types.PropertyGroup):
    """A constraint of the session; ``frame`` is a Blender frame, ``value`` its JSON (Y up)."""

    frame: IntProperty(name="Frame")
    joint: StringProperty(name="Joint")
    kind: StringProperty(name="Kind")
    value: StringProperty(name="Value")


def _is_armature(self, obj) -> bool:
    return obj.type == "ARMATURE"


def _redraw(self, context) -> None:
    for area in context.screen.areas if context.screen else ():
        area.tag_redraw()


class BetweenerSettings(bpy.types.PropertyGroup):
    server_url: StringProperty(name="Server", default="http://127.0.0.1:8000",
                               description="A running `betweener serve` (on this machine its token is read from "
                                           "~/.betweener/server-PORT.json; for another machine, paste the URL it "
                                           "prints, with ?token=)")
    session_id: StringProperty(name="Session")
    status: StringProperty(name="Status", description="The last error, empty when all went well")
    skeleton_json: StringProperty(description="The model's skeleton, /api/info")
    rest_json: StringProperty(description="The model's neutral pose (a request keyframe)")
    armature: PointerProperty(type=bpy.types.Object, name="Armature", poll=_is_armature)
    control_rig: PointerProperty(type=bpy.types.Object, name="Control rig", poll=_is_armature,
                                 description="A rig Rigify generated from the armature (its metarig): keyed "
                                             "through its FK controls after every bake (rigify.py)")
    rest_pose: EnumProperty(
        name="Rest pose", default="NEUTRAL",
        items=[("NEUTRAL", "Neutral pose", "The armature's rest pose is the model's neutral pose "
                                           "(armatures made by this add-on)"),
               ("ZERO", "Zero rotations", "The rest pose has every joint's local rotation zero "
                                          "(a BVH of the model's skeleton imported by Blender)")])
    mapping: CollectionProperty(type=BetweenerBone)
    show_mapping: BoolProperty(name="Bone mapping", default=False)
    constraints: CollectionProperty(type=BetweenerConstraint)
    show_curves: BoolProperty(name="Show motion curves", default=True, update=_redraw)
    curve_bone_1: StringProperty(name="Curve 1", update=_redraw)
    curve_bone_2: StringProperty(name="Curve 2", update=_redraw)
    curve_bone_3: StringProperty(name="Curve 3", update=_redraw)
    curve_bone_4: StringProperty(name="Curve 4", update=_redraw)
    label_every: IntProperty(name="Label every", default=5, min=1, max=100,
                             description="Frame numbers on every n-th point (and on constrained ones)",
                             update=_redraw)
    can_edit: BoolProperty(description="The server has an editing model")
    editing: StringProperty(description="The take being edited, empty outside editing mode")
    auto_regenerate: BoolProperty(name="Regenerate on graph edits", default=True,
                                  description="A generated rotation key moved in the graph editor becomes "
                                              "a rotation constraint, and the motion regenerates")


class BETWEENER_PT_panel(bpy.types.Panel):
    bl_label = "Betweener"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Betweener"

    def draw(self, context):
        props, layout = context.scene.betweener, self.layout
        layout.prop(props, "server_url")
        if props.status:
            box = layout.box()
            box.alert = True
            for line in _wrap(props.status, 42):
                box.label(text=line)
        col = layout.column(align=True)
        row = col.row(align=True)
        row.operator("betweener.setup", text="Create armature", icon="ARMATURE_DATA").mode = "CREATE"
        row.operator("betweener.setup", text="Bind selected", icon="LINKED").mode = "BIND"
        col.operator("betweener.setup", text="Bind as character", icon="OUTLINER_OB_ARMATURE").mode = "CHARACTER"
        col.prop(props, "rest_pose")
        if props.armature is None:
            layout.label(text=f"Shot: frames {context.scene.frame_start}-{context.scene.frame_end}")
            return
        obj = props.armature
        layout.label(text=f"{obj.name}: frames {context.scene.frame_start}-{context.scene.frame_end}",
                     icon="OUTLINER_OB_ARMATURE")
        if props.control_rig is not None:
            layout.label(text=f"{props.control_rig.name} follows through its FK controls", icon="CON_ARMATURE")
        layout.prop(props, "show_mapping", icon="TRIA_DOWN" if props.show_mapping else "TRIA_RIGHT")
        if props.show_mapping:
            box = layout.box()
            for item in props.mapping:
                box.prop_search(item, "bone", obj.data, "bones", text=item.joint)
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("betweener.regenerate", icon="FILE_REFRESH")
        row.operator("betweener.key_pose", icon="KEY_HLT")
        layout.prop(props, "auto_regenerate")

        box = layout.box()
        box.label(text="Neural motion curves", icon="CURVE_PATH")
        box.prop(props, "show_curves")
        for i in range(1, curves.MAX_CURVES + 1):
            box.prop_search(props, f"curve_bone_{i}", obj.data, "bones", text="")
        box.prop(props, "label_every")
        box.operator("betweener.drag_points", icon="RESTRICT_SELECT_OFF")

        box = layout.box()
        box.label(text="Constraints", icon="CON_TRACKTO")
        if not props.constraints:
            box.label(text="none: drag a curve point, or move a generated key")
        for i, c in enumerate(props.constraints):
            row = box.row(align=True)
            row.label(text=f"{c.frame}  {c.joint}  {c.kind}", icon=_KIND_ICONS.get(c.kind, "DOT"))
            row.operator("betweener.remove_constraint", text="", icon="X").index = i
        row = box.row(align=True)
        try:
            feet = rig.skeleton(props).get("feet", [])
        except ValueError:
            feet = []
        for foot in feet:
            on = any(c.kind == "contact" and c.joint == foot and c.frame == context.scene.frame_current
                     for c in props.constraints)
            row.operator("betweener.toggle_contact", text=f"{foot} contact", depress=on,
                         icon="SNAP_FACE").joint = foot

        box = layout.box()
        box.label(text="Editing mode", icon="ACTION")
        if not props.can_edit:
            box.label(text="Needs an editing model on the server")
        elif props.editing:
            box.label(text=f"Editing the take '{props.editing}'")
            box.operator("betweener.editing", text="Stop editing").enable = False
        else:
            box.operator("betweener.editing", text="Edit the current action").enable = True


_KIND_ICONS = {"position": "EMPTY_AXIS", "rotation": "ORIENTATION_GIMBAL", "contact": "SNAP_FACE"}


def _wrap(text: str, width: int) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + ([line] if line else [])


classes = (BetweenerBone, BetweenerConstraint, BetweenerSettings, BETWEENER_PT_panel)
