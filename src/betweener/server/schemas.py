"""The server's request bodies and the fields of its edit operations (pydantic, strict).

Every field type comes from rig/request.py, the one validator of keyframes and
constraints: these models only say which fields each body has. What depends on
the session's shot and skeleton (a known joint, a frame inside the shot, a
contact on a foot) is checked by the rig when the edit is applied, with the same
``field: reason`` messages.

An edit's fields (``SetConstraint``, ``SetRadius``, ...) are what a WebSocket
edit carries beside ``seq`` and ``op``; a REST route takes some of them from its
path and the rest as its body (``RadiusBody``, ``KeyframeBody``, ...). ops.py
pairs each with its route and its change to the rig.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from betweener.rig.request import (
    MAX_SHOT_FRAMES,
    CharacterFile,
    ConstraintValues,
    Falloff,
    JointName,
    KeyPose,
    Kind,
    Name,
    Radius,
    ShotFrames,
    StrictModel,
)


class NewSession(StrictModel):
    frames: ShotFrames = 30
    project: str | None = None  # open a saved project instead of a new shot
    exact: bool = True          # meet constraints exactly (the post-pass), or show the network's own answer
    character: CharacterFile | None = None  # a new shot on this character (rig/character.py)


class SaveProject(StrictModel):
    session: str = Field(max_length=64)


# ---- the fields of the edit operations ------------------------------------------------

class NoFields(StrictModel):
    """An edit without fields (undo, redo, leaving editing mode)."""


class SetConstraint(ConstraintValues):
    """Exactly one of position (global, m), rotation (global, w x y z) or contact, on (frame, joint);
    a rotation with ``channels`` pins only those Euler channels, in ``space``."""

    one_kind: ClassVar[bool] = True
    drag: Name | None = None  # consecutive edits of one drag are one undo step

    def kind_value(self) -> tuple[str, object]:
        return self.given()[0]


class ConstraintRef(StrictModel):
    """The constraint of one kind on (frame, joint)."""

    frame: int
    joint: JointName
    kind: Kind


class RadiusBody(StrictModel):
    """An area of influence in frames, or null for none."""

    radius: Radius


class SetRadius(ConstraintRef, RadiusBody):
    pass


class FalloffBody(StrictModel):
    """The shape of an area of influence: smooth, linear or constant."""

    falloff: Falloff


class SetFalloff(ConstraintRef, FalloffBody):
    pass


class KeyframeBody(KeyPose):
    drag: Name | None = None


class FrameRef(StrictModel):
    frame: int


class SetKeyframe(FrameRef, KeyframeBody):
    pass


class MoveTo(StrictModel):
    """Where a keyframe moves (retiming)."""

    to: int


class MoveKeyframe(FrameRef, MoveTo):
    """Retime the keyframe at ``frame`` to frame ``to``."""


class MoveKeyframes(StrictModel):
    """Retime several keyframes at once (each ``frame`` to its ``to``), one undo step."""

    moves: list[MoveKeyframe] = Field(min_length=1, max_length=MAX_SHOT_FRAMES)


class TakeFrame(StrictModel):
    take: Name
    take_frame: int


class KeyframeFromTake(FrameRef, TakeFrame):
    pass


class EditTake(StrictModel):
    take: Name


class SetFrames(StrictModel):
    frames: ShotFrames
