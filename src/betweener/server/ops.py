"""The edit operations of a session: ONE table, which both the REST routes and the WebSocket use.

Each :class:`Op` names its fields (a model of schemas.py), its change to the
:class:`~betweener.rig.session.Rig` and its REST route. app.py makes one route per
op from this table (path fields from the path, the rest from the body), and
live.py accepts every op as a WebSocket edit ``{"seq", "op": name, ...fields}``;
both end in :func:`apply`. A new edit is added here, and nowhere else.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel

from betweener.rig.session import Rig
from betweener.server import schemas as s


@dataclass(frozen=True)
class Op:
    """One edit: its fields, its change to the rig, and its REST route."""

    fields: type[BaseModel]               # everything the edit takes
    change: Callable[[Rig, Any], object]  # applies validated fields to a rig (RequestError: refused, nothing changed)
    method: str
    path: str                             # under /api/sessions/{sid}; its {names} are fields
    body: type[BaseModel] | None = None   # the REST body: the fields that are not in the path
    doc: str = ""

    @property
    def path_fields(self) -> list[str]:
        return re.findall(r"{(\w+)}", self.path)


OPS: dict[str, Op] = {
    "set_constraint": Op(
        s.SetConstraint, lambda rig, e: rig.set_constraint(e.frame, e.joint, *e.kind_value(), drag=e.drag,
                                                            channels=e.channels, space=e.space),
        "PUT", "/constraints", body=s.SetConstraint,
        doc="Set a position, rotation or contact constraint (a rotation may pin some Euler channels only)."),
    "remove_constraint": Op(
        s.ConstraintRef, lambda rig, e: rig.remove_constraint(e.frame, e.joint, e.kind),
        "DELETE", "/constraints/{kind}/{frame}/{joint}",
        doc="Remove a constraint (and its area of influence)."),
    "set_radius": Op(
        s.SetRadius, lambda rig, e: rig.set_radius(e.frame, e.joint, e.kind, e.radius),
        "PUT", "/constraints/{kind}/{frame}/{joint}/radius", body=s.RadiusBody,
        doc="A constraint's area of influence in frames (null: the whole window)."),
    "set_falloff": Op(
        s.SetFalloff, lambda rig, e: rig.set_falloff(e.frame, e.joint, e.kind, e.falloff),
        "PUT", "/constraints/{kind}/{frame}/{joint}/falloff", body=s.FalloffBody,
        doc="The shape of a constraint's area of influence: smooth (default), linear or constant."),
    "set_keyframe": Op(
        s.SetKeyframe, lambda rig, e: rig.set_keyframe(e.frame, e, drag=e.drag),  # e is a request.KeyPose
        "PUT", "/keyframes/{frame}", body=s.KeyframeBody,
        doc="Set a keyframe (a full pose); position and rotation constraints on its frame go."),
    "remove_keyframe": Op(
        s.FrameRef, lambda rig, e: rig.remove_keyframe(e.frame),
        "DELETE", "/keyframes/{frame}",
        doc="Remove a keyframe between the first and the last."),
    "move_keyframe": Op(
        s.MoveKeyframe, lambda rig, e: rig.move_keyframe(e.frame, e.to),
        "POST", "/keyframes/{frame}/move", body=s.MoveTo,
        doc="Retime a keyframe to frame `to` (not the first or last, not onto another keyframe)."),
    "move_keyframes": Op(
        s.MoveKeyframes, lambda rig, e: rig.move_keyframes([(m.frame, m.to) for m in e.moves]),
        "POST", "/keyframes/move", body=s.MoveKeyframes,
        doc="Retime several keyframes together (`moves`: [{frame, to}]), one undo step."),
    "keyframe_from_take": Op(
        s.KeyframeFromTake, lambda rig, e: rig.keyframe_from_take(e.take, e.take_frame, e.frame),
        "POST", "/keyframes/{frame}/from-take", body=s.TakeFrame,
        doc="Set a keyframe to a frame of an imported take."),
    "edit_take": Op(
        s.EditTake, lambda rig, e: rig.edit_take(e.take),
        "POST", "/editing", body=s.EditTake,
        doc="Editing mode: the shot becomes an imported take, kept by the editing model."),
    "stop_editing": Op(
        s.NoFields, lambda rig, e: rig.stop_editing(),
        "DELETE", "/editing",
        doc="Leave editing mode, keeping the edited motion as a keyframe at every frame."),
    "set_frames": Op(
        s.SetFrames, lambda rig, e: rig.set_frames(e.frames),
        "PUT", "/frames", body=s.SetFrames,
        doc="Change the shot's length (the last keyframe moves to the new last frame)."),
    "undo": Op(
        s.NoFields, lambda rig, e: rig.undo(),
        "POST", "/undo",
        doc="Undo the last step."),
    "redo": Op(
        s.NoFields, lambda rig, e: rig.redo(),
        "POST", "/redo",
        doc="Redo the last undone step."),
}


def apply(rig: Rig, name: str, fields: BaseModel) -> None:
    """Apply edit ``name`` with its validated ``fields`` to ``rig`` (RequestError: refused, nothing changed)."""
    OPS[name].change(rig, fields)
