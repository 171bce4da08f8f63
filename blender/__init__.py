"""Betweener for Blender: the neural motion rig of a running ``betweener serve``.

The add-on talks HTTP/JSON to the server on localhost (client.py); it never
imports torch or betweener. Units and axes: convert.py. Modules:
``rig`` (armature, poses, baking), ``rigify`` (a rig Rigify generated,
keyed through its FK controls), ``curves`` (viewport curves),
``operators`` (the server calls), ``drag`` (the tool that drags curve
points), ``panel`` (settings and sidebar). Their imports run one way, so
that each layer loads and reads without the ones above it (layering.py
checks this line by parsing, without bpy; this module imports them all):

Layers (each imports only those before it): convert, client, rig, rigify, curves, operators, drag, panel

Graph edits: a depsgraph handler notices that the rig's action changed and
schedules :func:`check_graph_edits`, which waits until no transform runs and
regenerates when a generated rotation key (BREAKDOWN) or a constrained one
(EXTREME) was moved: that turns it into a rotation constraint.
"""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import client, curves, drag, operators, panel, rig


GRAPH_SETTLE_S = 0.25  # how long after a key edit to look for moved keys (a graph drag sends many)


def transforming() -> bool:
    """Whether a transform (a key being dragged in the graph editor) is running: rebaking the
    action's keys under it would pull them from under the running operator."""
    return any(op.bl_idname.startswith("TRANSFORM_OT") for w in bpy.context.window_manager.windows
               for op in w.modal_operators)


def check_graph_edits() -> float | None:
    """A ``bpy.app.timers`` function, scheduled by the depsgraph handler: once no transform runs,
    submit a regeneration if the artist moved generated rotation keys (it turns them into rotation
    constraints)."""
    if transforming():
        return GRAPH_SETTLE_S
    props = bpy.context.scene.betweener
    obj = props.armature
    try:
        if obj is None or not props.session_id or not rig.moved_keys(obj, props, bpy.context.scene):
            return None
        work, apply = operators.regenerate_plan(bpy.context)
    except ValueError as e:  # the rig is not fully set up yet (mapping incomplete)
        props.status = str(e)
        return None

    def failed(message: str) -> None:
        bpy.context.scene.betweener.status = message

    client.submit(client.Job(operators.server(props), work, apply, failed=failed, coalesce="graph"))
    return None


@persistent
def _on_depsgraph_update(scene, depsgraph) -> None:
    props = scene.betweener
    if not props.auto_regenerate or props.armature is None or not props.session_id:
        return
    if (any(isinstance(u.id, bpy.types.Action) for u in depsgraph.updates)
            and not bpy.app.timers.is_registered(check_graph_edits)):
        bpy.app.timers.register(check_graph_edits, first_interval=GRAPH_SETTLE_S)


@persistent
def _on_keys_restored(*args) -> None:
    """Blender's undo/redo or a file load put back keys: compare later edits with those, not
    with the last bake (else every restored key would look moved)."""
    for scene in bpy.data.scenes:
        props = scene.betweener
        if props.armature is not None and props.skeleton_json:
            try:
                rig.remember(props.armature, props)
            except ValueError:  # the mapping is incomplete: nothing is baked yet
                pass


_RESTORE_HANDLERS = (bpy.app.handlers.undo_post, bpy.app.handlers.redo_post, bpy.app.handlers.load_post)

_classes = (*panel.classes, *operators.classes, drag.BETWEENER_OT_drag_points)


def register() -> None:
    for cls in _classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.betweener = bpy.props.PointerProperty(type=panel.BetweenerSettings)
    client.hold = transforming
    bpy.app.handlers.depsgraph_update_post.append(_on_depsgraph_update)
    for handlers in _RESTORE_HANDLERS:
        handlers.append(_on_keys_restored)
    curves.add_handlers()


def unregister() -> None:
    curves.remove_handlers()
    if bpy.app.timers.is_registered(check_graph_edits):
        bpy.app.timers.unregister(check_graph_edits)
    client.stop()
    if _on_depsgraph_update in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(_on_depsgraph_update)
    for handlers in _RESTORE_HANDLERS:
        if _on_keys_restored in handlers:
            handlers.remove(_on_keys_restored)
    del bpy.types.Scene.betweener
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
