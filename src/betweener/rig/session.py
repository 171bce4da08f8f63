"""The neural motion rig: an authoring session over one shot.

A shot is ``frames`` frames long. Its **keyframes** are full poses (local
rotations and the root position); the first and the last frame always have
one, more may be set between. Its **constraints** are sparse joint-level
controls on any (frame, joint) that is not a keyframe: a global position, a
global orientation or (feet only) a contact; a contact may also be put on a
keyframe frame. Keyframes and constraints use the ``betweener.request/1``
conventions (contracts.md): world Y up, meters, quaternions (w, x, y, z).

Every change is a :class:`Command` run through the :class:`History`, so each
can be undone and redone; consecutive changes that carry the same ``drag``
id merge into one undo step (a whole drag is one step).

:meth:`Rig.regenerate` generates the motion window by window: one window
between each pair of consecutive keyframes. A window's result is cached
under its request, so an edit regenerates only the windows it touches.
In **editing mode** (:meth:`Rig.edit_take`) the shot is an imported take:
its poses every ``KEY_EVERY`` frames become keyframes and the take is the
*base motion* of every window, so the editing model (SKEL-Betweener*,
models/base_motion.py) meets the constraints while the rest keeps the take's detail.
The *neural motion curves* (:meth:`Rig.curve`) are the generated trajectory
of a joint: its global positions per frame and its global orientation per
frame, as quaternions and as continuous Euler angles for a graph editor.

Projects (``betweener.project/1``) are JSON files written atomically (a
temporary file in the same folder, then a rename), so a crash leaves the
previous file intact.

Every keyframe and constraint an edit or a project gives is validated by
request.py (its types and its checks against the shot), as a request's are;
an invalid one raises :class:`RequestError` naming the field and changes nothing.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections import OrderedDict
from dataclasses import dataclass, field
from fnmatch import fnmatch
from pathlib import Path
from typing import Any

import numpy as np
import torch

from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import matrix_to_euler, quaternion_to_matrix
from betweener.formats.files import TEMPORARY, atomic_write
from betweener.formats.jsontext import parse_json
from betweener.formats.motion import MOTION_FORMAT, Motion, save_motion
from betweener.rig.character import CharacterInbetweener, character_from_file, model_of
from betweener.rig.inference import Inbetweener
from betweener.rig.request import (
    EULER_ORDER,
    KINDS,
    MAX_SHOT_FRAMES,
    Constraint,
    ConstraintValues,
    Falloff,
    Fps,
    KeyPose,
    Kind,
    Radius,
    RequestError,
    ShotContent,
    ShotFrames,
    constraint_errors,
    euler_triples,
    frame_errors,
    joint_errors,
    magnitude_errors,
    parse_base_motion,
    parse_request,
    raise_errors,
    rotations_errors,
    shot_errors,
    validated,
)

PROJECT_FORMAT = "betweener.project/1"
CACHED_WINDOWS = 64  # results kept for reuse: every window of a long shot, and a few undo steps back
KEY_EVERY = 29      # editing a take: a keyframe every so many frames, windows of 30 frames as in training
TAKE_HASH = 16      # hex digits of a take file's content hash (its name in the project's takes folder)
TAKE_FILE = re.compile(rf"[0-9a-f]{{{TAKE_HASH}}}\.json")  # the only names a project's takes folder holds

ConstraintKey = tuple[int, str, str]  # (frame, joint, kind)


@dataclass(frozen=True)
class Pose:
    """A full pose: local rotations (J, 4) unit quaternions and the root position (3,) meters."""

    rotations: tuple[tuple[float, float, float, float], ...]
    root_position: tuple[float, float, float]


@dataclass
class Shot:
    """The state being authored (the one object every command changes)."""

    frames: int
    fps: float
    keyframes: dict[int, Pose] = field(default_factory=dict)
    constraints: dict[ConstraintKey, Any] = field(default_factory=dict)  # position/rotation: tuple, contact: bool
    radii: dict[ConstraintKey, int] = field(default_factory=dict)        # areas of influence, frames
    falloffs: dict[ConstraintKey, str] = field(default_factory=dict)     # their shapes, where not "smooth"
    # rotations that pin some Euler channels only: (channels, space); the others pin all three
    channels: dict[ConstraintKey, tuple[tuple[int, ...], str]] = field(default_factory=dict)
    base: tuple[str, Motion] | None = None  # editing mode: (take name, the take), as long as the shot


# ---- commands and history ----------------------------------------------------

# A slot is one addressable piece of the shot: ("frames",), ("base",), ("keyframe", frame),
# ("constraint", key), ("radius", key), ("falloff", key) or ("channels", key). A command assigns new values to slots (None removes).
_MISSING = None


def _table(shot: Shot, slot: tuple) -> dict:
    return {"keyframe": shot.keyframes, "constraint": shot.constraints, "radius": shot.radii,
            "falloff": shot.falloffs, "channels": shot.channels}[slot[0]]


def _read(shot: Shot, slot: tuple):
    if slot[0] in ("frames", "base"):
        return getattr(shot, slot[0])
    return _table(shot, slot).get(slot[1], _MISSING)


def _write(shot: Shot, slot: tuple, value) -> None:
    if slot[0] in ("frames", "base"):
        setattr(shot, slot[0], value)
        return
    table = _table(shot, slot)
    if value is _MISSING:
        table.pop(slot[1], None)
    else:
        table[slot[1]] = value


def _constraint_slots(c: Constraint) -> dict:
    """The slots a request constraint object fills: one constraint per kind given, with its area of
    influence where it has one, its falloff where that is not the default (smooth), and a rotation's
    pinned channels (None, which clears them, for a whole rotation)."""
    slots = {}
    for kind, value in c.given():
        key = (c.frame, c.joint, kind)
        slots[("constraint", key)] = _stored(value)
        if c.radius is not None:
            slots[("radius", key)] = c.radius
        if c.falloff != "smooth":
            slots[("falloff", key)] = c.falloff
        if kind == "rotation":
            slots[("channels", key)] = _channels(c)
    return slots


@dataclass
class Command:
    """One undoable change: new values for some slots of the shot, and their old values."""

    name: str
    changes: dict
    drag: str | None = None
    old: dict = field(default_factory=dict)

    def execute(self, shot: Shot) -> None:
        for slot, value in self.changes.items():
            self.old.setdefault(slot, _read(shot, slot))
            _write(shot, slot, value)

    def undo(self, shot: Shot) -> None:
        for slot in reversed(list(self.changes)):
            _write(shot, slot, self.old[slot])

    def merge(self, newer: "Command", shot: Shot) -> None:
        """Fold a newer command of the same drag into this one (already executed)."""
        newer.execute(shot)
        for slot, value in newer.changes.items():
            self.old.setdefault(slot, newer.old[slot])
            self.changes[slot] = value


class History:
    """Undo and redo stacks of executed commands."""

    def __init__(self, limit: int = 1000):
        self.undos: list[Command] = []
        self.redos: list[Command] = []
        self.limit = limit

    def execute(self, cmd: Command, shot: Shot) -> None:
        last = self.undos[-1] if self.undos else None
        if cmd.drag is not None and last is not None and last.drag == cmd.drag and not self.redos:
            last.merge(cmd, shot)
            return
        cmd.execute(shot)
        self.undos.append(cmd)
        del self.undos[:-self.limit]
        self.redos.clear()

    def undo(self, shot: Shot) -> str | None:
        if not self.undos:
            return None
        cmd = self.undos.pop()
        cmd.undo(shot)
        cmd.drag = None  # a drag that was undone is over; redoing it must not merge into a new one
        self.redos.append(cmd)
        return cmd.name

    def redo(self, shot: Shot) -> str | None:
        if not self.redos:
            return None
        cmd = self.redos.pop()
        cmd.old.clear()
        cmd.execute(shot)
        self.undos.append(cmd)
        return cmd.name


# ---- the rig -----------------------------------------------------------------

class Rig:
    """An authoring session over one shot, answered by one :class:`Inbetweener`."""

    def __init__(self, inbetweener: Inbetweener, shot: Shot):
        self.inbetweener = inbetweener
        # meet every constraint exactly (the post-pass of exact.py): what an animator who drags
        # a hand onto a point expects; False shows the network's own answer
        self.exact = True
        self.skeleton = inbetweener.skeleton
        self.shot = shot
        self.history = History()
        self.takes: dict[str, Motion] = {}
        self._windows: OrderedDict[str, Motion] = OrderedDict()
        _check_shot(self)

    @classmethod
    def new(cls, inbetweener: Inbetweener, frames: int = 30, distance: float = 1.0) -> "Rig":
        """A shot of ``frames`` frames from the model's neutral pose (the training data's
        average, facing +Z) to the same pose ``distance`` m ahead; a model without one
        (an untrained test model) uses the skeleton's rest pose with its toes on the ground."""
        validated(ShotFrames, frames, "frames")
        sk = inbetweener.skeleton
        if inbetweener.neutral_pose is not None:
            rotations = tuple(tuple(map(float, q)) for q in inbetweener.neutral_pose["rotations"])
            _, height, _ = map(float, inbetweener.neutral_pose["root_position"])
        else:
            rotations = tuple((1.0, 0.0, 0.0, 0.0) for _ in sk.joints)
            height = _standing_height(sk)
        first = Pose(rotations, (0.0, height, 0.0))
        last = Pose(rotations, (0.0, height, float(distance)))
        return cls(inbetweener, Shot(frames, inbetweener.fps, {0: first, frames - 1: last}))

    # ---- reading -------------------------------------------------------------

    @property
    def frames(self) -> int:
        return self.shot.frames

    def keyframe_frames(self) -> list[int]:
        return sorted(self.shot.keyframes)

    def pose(self, frame: int) -> Pose:
        """The keyframe pose at ``frame`` (a RequestError names the keyframes when there is none)."""
        if frame not in self.shot.keyframes:
            raise RequestError(f"frame: {frame} is not a keyframe (keyframes: {self.keyframe_frames()})")
        return self.shot.keyframes[frame]

    def constraints(self) -> list[dict]:
        """The constraints as ``betweener.request/1`` constraint objects, one per kind, sorted
        (with ``radius`` where the constraint has an area of influence, ``falloff`` where its shape
        is not the default "smooth", ``channels`` and ``space`` where a rotation pins some Euler
        channels only)."""
        return [self._constraint_json(key, key[0]) for key in sorted(self.shot.constraints)]

    @property
    def can_undo(self) -> bool:
        return bool(self.history.undos)

    @property
    def can_redo(self) -> bool:
        return bool(self.history.redos)

    @property
    def can_edit(self) -> bool:
        """Whether editing mode (:meth:`edit_take`) is available: an editing model is loaded."""
        return self.inbetweener.editing_model is not None or self.inbetweener.editing

    # ---- editing (every method is one undoable command) ------------------------

    def set_keyframe(self, frame: int, pose: Pose | dict, drag: str | None = None) -> None:
        """Set (or replace) the keyframe at ``frame``; position and rotation constraints there are
        removed in the same step, since a keyframe gives the whole pose. ``pose`` is a Pose or a
        request keyframe object (``root_position``, ``rotations`` by joint name; a ``frame`` in it is
        ignored) or a request.KeyPose."""
        raise_errors(frame_errors(validated(int, frame, "frame"), self.frames))
        pose = pose if isinstance(pose, Pose) else self._pose_from_json(pose)
        changes = {("keyframe", frame): pose}
        for key in self.shot.constraints:
            if key[0] == frame and key[2] != "contact":
                changes.update(self._dropping(key))
        self._run("set keyframe", changes, drag)

    def remove_keyframe(self, frame: int) -> None:
        if frame in (0, self.frames - 1):
            raise RequestError(f"frame: the first and last keyframes (0 and {self.frames - 1}) cannot be removed")
        self.pose(frame)
        self._run("remove keyframe", {("keyframe", frame): _MISSING})

    def take_pose(self, take: str, take_frame: int) -> Pose:
        """Frame ``take_frame`` of an imported take as a pose (read only; the take browser's preview)."""
        if take not in self.takes:
            raise RequestError(f"take: unknown take '{take}' (imported: {', '.join(self.takes) or 'none'})")
        m = self.takes[take]
        if not 0 <= take_frame < m.num_frames:
            raise RequestError(f"take_frame: {take_frame} is outside 0..{m.num_frames - 1}")
        return Pose(tuple(map(tuple, m.local_rotations[take_frame].tolist())), tuple(m.root_positions[take_frame].tolist()))

    def keyframe_from_take(self, take: str, take_frame: int, frame: int) -> None:
        """Set the keyframe at ``frame`` to frame ``take_frame`` of an imported take."""
        self.set_keyframe(frame, self.take_pose(take, take_frame))

    def move_keyframe(self, frame: int, to: int) -> None:
        """Retime the keyframe at ``frame`` to frame ``to`` (move_keyframes with one move)."""
        self.move_keyframes([(frame, to)])

    def move_keyframes(self, moves: Any) -> None:
        """Retime keyframes: each (frame, to) pair moves the keyframe at ``frame`` to ``to``, all at
        once (a key may land where another moved key was), in one undoable step. The first and last
        keyframes stay, being the shot's ends (its length is set_frames'), so keys move within
        1..frames-2; a key cannot land on a keyframe that stays, nor two on one frame. Constraints
        stay on their frames; position and rotation ones on a frame a key lands on go, as with
        set_keyframe (a keyframe gives the whole pose)."""
        moves = [(validated(int, a, f"moves[{i}].frame"), validated(int, b, f"moves[{i}].to"))
                 for i, (a, b) in enumerate(moves)]
        raise_errors(self._move_errors(moves))
        changes: dict = {("keyframe", a): _MISSING for a, _ in moves}
        for a, b in moves:
            changes[("keyframe", b)] = self.shot.keyframes[a]
        targets = {b for _, b in moves}
        for key in self.shot.constraints:
            if key[0] in targets and key[2] != "contact":
                changes.update(self._dropping(key))
        self._run("move keyframes", changes)

    def _move_errors(self, moves: list[tuple[int, int]]) -> list[str]:
        last = self.frames - 1
        sources = {a for a, _ in moves}
        errors = [] if moves else ["moves: at least one move"]
        seen: set[int] = set()
        for i, (a, b) in enumerate(moves):
            if a not in self.shot.keyframes:
                errors.append(f"moves[{i}].frame: {a} is not a keyframe (keyframes: {self.keyframe_frames()})")
            elif a in (0, last):
                errors.append(f"moves[{i}].frame: the first and last keyframes (0 and {last}) stay; "
                              "the shot's length is set by set_frames")
            if not 0 < b < last:
                errors.append(f"moves[{i}].to: {b} is outside 1..{last - 1} (the first and last frames keep "
                              "their keyframes)")
            elif b in self.shot.keyframes and b not in sources:
                errors.append(f"moves[{i}].to: frame {b} already holds a keyframe")
            elif b in seen:
                errors.append(f"moves[{i}].to: two keys cannot move onto frame {b}")
            seen.add(b)
        if len(sources) != len(moves):
            errors.append("moves: a keyframe is moved twice")
        return errors

    def set_constraint(self, frame: int, joint: str, kind: str, value, drag: str | None = None,
                       channels: list[int] | None = None, space: str = "global") -> None:
        """Set a ``kind`` constraint (position [x, y, z], rotation [w, x, y, z] global, contact bool);
        one that is already there keeps its area of influence and falloff. A rotation with
        ``channels`` pins only those Euler channels (request.EULER_ORDER) of its own, measured in
        ``space`` ("global" or "local", to the parent); without, it pins the whole rotation."""
        kind = validated(Kind, kind, "kind")
        c = validated(ConstraintValues, {"frame": frame, "joint": joint, kind: value, "channels": channels,
                                         "space": space}, "constraint")
        raise_errors(constraint_errors(c, self.skeleton, self.frames, self.shot.keyframes))
        key = (frame, joint, kind)
        self._run(f"set {kind} constraint", {("constraint", key): _stored(getattr(c, kind)),
                                             ("channels", key): _channels(c)}, drag)

    def add_constraints(self, constraints: Any, free_keyframes: bool = False) -> None:
        """Set request constraint objects (request.Constraint: several kinds each, a ``radius``, a
        ``falloff``) in one undoable step, all validated first (a RequestError names
        ``constraints[i]``'s field). With ``free_keyframes``, a position or rotation constraint on
        a keyframe frame between the first and the last removes that keyframe (as editing a take,
        whose poses are keyed every KEY_EVERY frames, needs)."""
        constraints = validated(list[Constraint], constraints, "constraints")
        ends = (0, self.frames - 1)
        keys = set(ends) if free_keyframes else set(self.shot.keyframes)
        raise_errors([e for i, c in enumerate(constraints)
                      for e in constraint_errors(c, self.skeleton, self.frames, keys, f"constraints[{i}]")])
        changes: dict = {}
        for c in constraints:
            if c.frame not in keys and c.frame in self.shot.keyframes and (c.position, c.rotation) != (None, None):
                changes[("keyframe", c.frame)] = _MISSING
            changes.update(_constraint_slots(c))
        self._run("set constraints", changes)

    def set_radius(self, frame: int, joint: str, kind: str, radius: int | None) -> None:
        """Give a constraint an area of influence: frames farther than ``radius`` from ``frame`` keep
        the motion they would have without it; None lets it act on the whole window again."""
        key = self._existing(frame, joint, kind)
        radius = validated(Radius, radius, "radius")
        self._run("set area of influence", {("radius", key): radius})

    def set_falloff(self, frame: int, joint: str, kind: str, falloff: str) -> None:
        """Shape a constraint's area of influence (request.Falloff): "smooth" (a raised cosine, the
        default), "linear" or "constant" (its whole effect up to the radius). Without a radius it
        is kept but changes nothing."""
        key = self._existing(frame, joint, kind)
        falloff = validated(Falloff, falloff, "falloff")
        self._run("set falloff", {("falloff", key): _MISSING if falloff == "smooth" else falloff})

    def remove_constraint(self, frame: int, joint: str, kind: str) -> None:
        key = self._existing(frame, joint, kind)
        self._run(f"remove {kind} constraint", self._dropping(key))

    def edit_take(self, take: str) -> None:
        """Editing mode: the shot becomes the imported take ``take`` (its length, its poses every
        KEY_EVERY frames and at the last as keyframes, no constraints) and the take is the base
        motion that the editing model keeps while meeting new constraints. One undoable step."""
        if not self.can_edit:
            raise RequestError("editing: no editing model (SKEL-Betweener*) is loaded")
        if take not in self.takes:
            raise RequestError(f"take: unknown take '{take}' (imported: {', '.join(self.takes) or 'none'})")
        m = self.takes[take].with_contacts()  # detected once on the whole take, not per window
        if not 2 <= m.num_frames <= MAX_SHOT_FRAMES:
            raise RequestError(f"take: '{take}' has {m.num_frames} frames; a shot has 2..{MAX_SHOT_FRAMES}")
        t = m.num_frames
        changes: dict = {("frames",): t, ("base",): (take, m)}
        for f in self.shot.keyframes:
            changes[("keyframe", f)] = _MISSING
        for key in self.shot.constraints:
            changes.update(self._dropping(key))
        for f in sorted({*range(0, t, KEY_EVERY), t - 1}):
            changes[("keyframe", f)] = Pose(tuple(map(tuple, m.local_rotations[f].tolist())),
                                            tuple(m.root_positions[f].tolist()))
        self._run(f"edit take {take}", changes)

    def stop_editing(self) -> None:
        """Leave editing mode keeping the motion as last edited: every frame becomes a keyframe
        of it (the take no longer backs the windows, so only keys can hold its detail); position
        and rotation constraints go, as on any keyframe frame (the keys already meet them), contact
        marks stay. One undoable step (undo brings the take and its constraints back)."""
        if self.shot.base is None:
            raise RequestError("editing: the shot is not in editing mode")
        motion = self.regenerate()
        changes: dict = {("base",): None}
        for f in range(self.frames):
            changes[("keyframe", f)] = Pose(tuple(map(tuple, motion.local_rotations[f].tolist())),
                                            tuple(motion.root_positions[f].tolist()))
        for key in self.shot.constraints:
            if key[2] != "contact":
                changes.update(self._dropping(key))
        self._run("stop editing", changes)

    @property
    def editing(self) -> str | None:
        """The name of the take being edited (None outside editing mode)."""
        return self.shot.base[0] if self.shot.base is not None else None

    def set_frames(self, frames: int) -> None:
        """Change the shot's length: the last keyframe moves to the new last frame; keyframes and
        constraints beyond it are removed (all in one undoable step)."""
        validated(ShotFrames, frames, "frames")
        if self.shot.base is not None:
            raise RequestError(f"frames: the shot is the take '{self.editing}' being edited, whose length is "
                               "its own; stop editing first")
        old_last = self.frames - 1
        changes: dict = {("frames",): frames}
        for f in self.shot.keyframes:
            if f >= frames - 1 and f != old_last:
                changes[("keyframe", f)] = _MISSING
        if old_last != frames - 1:
            changes[("keyframe", old_last)] = _MISSING
            changes[("keyframe", frames - 1)] = self.shot.keyframes[old_last]
        for key in self.shot.constraints:
            if key[0] >= frames or (key[0] == frames - 1 and key[2] != "contact"):
                changes.update(self._dropping(key))
        self._run("set frames", changes)

    def undo(self) -> str | None:
        """Undo the last step; returns its name, or None when there is nothing to undo."""
        return self.history.undo(self.shot)

    def redo(self) -> str | None:
        return self.history.redo(self.shot)

    def _run(self, name: str, changes: dict, drag: str | None = None) -> None:
        self.history.execute(Command(name, changes, drag), self.shot)

    # ---- generating ------------------------------------------------------------

    def windows(self) -> list[tuple[int, int]]:
        """(first, last) frame of each window: consecutive keyframes."""
        keys = self.keyframe_frames()
        return list(zip(keys[:-1], keys[1:]))

    def window_request(self, first: int, last: int) -> dict:
        """The ``betweener.request/1`` of one window, frames counted from ``first``."""
        constraints = [self._constraint_json(key, key[0] - first)
                       for key in sorted(self.shot.constraints) if first <= key[0] <= last]
        request = {"format": "betweener.request/1", "frames": last - first + 1,
                   "keyframes": [self._keyframe_json(first, 0), self._keyframe_json(last, last - first)],
                   "constraints": constraints, "options": {"exact": self.exact}}
        if self.shot.base is not None:
            m = self.shot.base[1]
            part = slice(first, last + 1)
            request["base_motion"] = Motion(self.skeleton, m.local_rotations[part], m.root_positions[part], m.fps,
                                            None if m.contacts is None else m.contacts[part]).to_json_dict()
        return request

    def regenerate(self) -> Motion:
        """The whole shot's motion; windows whose request is unchanged are reused. A window of
        two consecutive keyframes has no frame to generate: it is its keys, without a model call
        (a shot keyed at every frame, as stop_editing leaves it, costs nothing), and its contacts
        are detected from the keyed motion."""
        sk, t = self.skeleton, self.frames
        rot = np.zeros((t, sk.num_joints, 4))
        root = np.zeros((t, 3))
        contacts = np.zeros((t, len(sk.feet)))
        keyed = np.zeros(t, dtype=bool)
        for first, last in self.windows():
            if last == first + 1:
                for f in (first, last):
                    rot[f], root[f] = self.shot.keyframes[f].rotations, self.shot.keyframes[f].root_position
                keyed[[first, last]] = True
                continue
            m = self._window(self.window_request(first, last))
            rot[first:last + 1], root[first:last + 1] = m.local_rotations, m.root_positions
            if m.contacts is not None:
                contacts[first:last + 1] = m.contacts
        if sk.feet and keyed.any():
            contacts[keyed] = Motion(sk, rot, root, self.shot.fps).with_contacts().contacts[keyed]
        return Motion(sk, rot, root, self.shot.fps, contacts if sk.feet else None)

    def _window(self, request: dict) -> Motion:
        key = json.dumps(request, sort_keys=True)
        if key in self._windows:
            self._windows.move_to_end(key)
            return self._windows[key]
        m = self.inbetweener.run(parse_request(request, self.skeleton))
        self._windows[key] = m
        while len(self._windows) > CACHED_WINDOWS:
            self._windows.popitem(last=False)
        return m

    def curves(self, joints: list[str], motion: Motion | None = None, order: str = EULER_ORDER,
               transforms=None) -> dict[str, dict]:
        """The neural motion curve of each of ``joints`` (by name): global positions (T, 3), global
        orientations (T, 4) and the same as continuous Euler angles (T, 3) in radians, ``order``
        being the axes in the order they are applied (intrinsic), plus the frames where it is
        constrained.

        ``transforms`` may pass the motion's ``global_transforms()`` when already computed.
        """
        index = [self._joint(j) for j in joints]
        motion = motion if motion is not None else self.regenerate()
        grot, gpos = transforms if transforms is not None else motion.global_transforms()
        euler = continuous_euler(quaternion_to_matrix(torch.from_numpy(grot[:, index])), order)  # (T, N, 3)
        keyframes = self.keyframe_frames()
        out = {}
        for n, (joint, j) in enumerate(zip(joints, index)):
            given = {kind: sorted(f for (f, name, k) in self.shot.constraints if name == joint and k == kind)
                     for kind in KINDS}
            out[joint] = {"joint": joint, "positions": gpos[:, j].tolist(), "rotations": grot[:, j].tolist(),
                          "euler": euler[:, n].tolist(), "euler_order": order, "constrained": given,
                          "keyframes": keyframes}
        return out

    # ---- files -----------------------------------------------------------------

    def import_take(self, text: str, name: str, unit: str | float | None = None) -> str:
        """Read a BVH take (its text) on this rig's skeleton under ``name``, for keyframe_from_take:
        lengths in ``unit`` (default: cm on the model's skeleton, a character's own unit on it)."""
        try:
            m = self.inbetweener.read_take(text, name, unit)
        except ValueError as e:
            raise RequestError(f"take: {e}") from None
        raise_errors(magnitude_errors(m.root_positions, f"take '{name}'"))
        self.takes[name] = m
        return name

    def bvh_text(self) -> str:
        """The shot's motion as BVH text: on the model's skeleton in cm, on a character
        (rig/character.py) in its file's own axes, layout and unit."""
        return self.inbetweener.bvh_text(self.regenerate())

    def export_bvh(self, path: str | Path, unit: str | float = "cm") -> None:
        """Write the shot's motion on the model's skeleton as .bvh (in ``unit``), .npz or .json."""
        save_motion(self.regenerate(), path, unit=unit)

    def to_project(self, base: bool = True) -> dict:
        """The ``betweener.project/1`` object of this shot (in editing mode with the take being
        edited as ``base_motion``: {"take": name, "motion": betweener.motion/1}, unless ``base``
        is False, which only names it; on a character, ``character``: request.CharacterFile, without
        its file's text unless ``base``)."""
        project = {"format": PROJECT_FORMAT, "frames": self.frames, "fps": self.shot.fps,
                   "skeleton": {"joints": list(self.skeleton.joints), "parents": list(self.skeleton.parents)},
                   "keyframes": [self._keyframe_json(f, f) for f in self.keyframe_frames()],
                   "constraints": self.constraints()}
        if self.shot.base is not None:
            name, m = self.shot.base
            project["base_motion"] = {"take": name, **({"motion": m.to_json_dict()} if base else {})}
        if isinstance(self.inbetweener, CharacterInbetweener):  # its file goes along, so the project reopens on it
            project["character"] = self.inbetweener.file_entry(text=base)
        return project

    def save(self, path: str | Path) -> None:
        """Write the project atomically: a crash mid-write leaves the previous file as it was.

        The imported takes go beside it, one ``betweener.motion/1`` file each in ``NAME.takes/``
        (takes_folder), named by a hash of their content: the project stays far under the server's
        body limit, and a crash before the project's rename leaves every file the previous project
        names as it was. The project lists them (``takes: [{"name", "file"}]``); files no project
        names any more go once the new project is in place."""
        path = Path(path)
        project = self.to_project()
        folder = takes_folder(path)
        listed = []
        for name, m in self.takes.items():
            text = json.dumps(_take_json(m))
            file = hashlib.sha256(text.encode()).hexdigest()[:TAKE_HASH] + ".json"
            folder.mkdir(exist_ok=True)
            if not (folder / file).exists():  # content-addressed: an existing file holds the same take
                atomic_write(folder / file, text)
            listed.append({"name": name, "file": file})
        if listed:
            project["takes"] = listed
        atomic_write(path, json.dumps(project, indent=1))
        if folder.is_dir():
            kept = {t["file"] for t in listed}
            for stale in folder.iterdir():
                if stale.name not in kept and (TAKE_FILE.fullmatch(stale.name) or fnmatch(stale.name, TEMPORARY)):
                    stale.unlink(missing_ok=True)

    @classmethod
    def from_project(cls, inbetweener: Inbetweener, project: Any, takes: Path | None = None) -> "Rig":
        """A rig from a ``betweener.project/1`` object; RequestError names what is wrong. Its keyframes
        and constraints are validated as a request's are (request.shot_errors). The takes it lists
        are read from the folder ``takes`` (load passes the project's takes_folder); without one
        the rig opens without them. A project on a character (``character``) opens on it, with the
        model ``inbetweener`` answers with (or, on a character, its model); one without, on the model."""
        if not isinstance(project, dict) or project.get("format") != PROJECT_FORMAT:
            raise RequestError(f"format: expected '{PROJECT_FORMAT}'")
        model = model_of(inbetweener)
        inbetweener = model if project.get("character") is None else character_from_file(model, project["character"])
        sk = inbetweener.skeleton
        skeleton = project.get("skeleton") or {}
        if skeleton.get("joints") != list(sk.joints) or skeleton.get("parents") != list(sk.parents):
            raise RequestError("skeleton: the project was made on another skeleton than this model's")
        fps = validated(Fps, project.get("fps"), "fps")
        frames = validated(ShotFrames, project.get("frames"), "frames")
        content = {"frames": frames, "keyframes": project.get("keyframes"), "constraints": project.get("constraints", [])}
        try:
            shot = validated(ShotContent, content, "project")
        except RequestError as e:
            raise RequestError(f"invalid project: {e}") from None
        raise_errors(shot_errors(shot, sk), "invalid project: ")
        keyframes = {k.frame: Pose(tuple(_unit(k.rotations[n]) for n in sk.joints), tuple(k.root_position))
                     for k in shot.keyframes}
        base = _project_base(project.get("base_motion"), sk, frames)
        content = Shot(frames, float(fps), keyframes, base=base)
        for c in shot.constraints:
            for slot, value in _constraint_slots(c).items():
                _write(content, slot, value)
        rig = cls(inbetweener, content)
        if takes is not None:
            rig.takes.update(_project_takes(project.get("takes", []), takes, sk))
        if base is not None:
            rig.takes[base[0]] = base[1]
        return rig

    @classmethod
    def load(cls, inbetweener: Inbetweener, path: str | Path) -> "Rig":
        path = Path(path)
        try:
            project = parse_json(path.read_bytes(), path.name)  # not too deep, no NaN or Infinity
        except ValueError as e:
            raise RequestError(str(e)) from None
        return cls.from_project(inbetweener, project, takes_folder(path))

    # ---- checks and conversions ---------------------------------------------------

    def _joint(self, joint: str) -> int:
        raise_errors(joint_errors(joint, self.skeleton))
        return self.skeleton.index(joint)

    def _existing(self, frame: int, joint: str, kind: str) -> ConstraintKey:
        key = (frame, joint, kind)
        if key not in self.shot.constraints:
            raise RequestError(f"constraint: there is no {kind} constraint on {joint} at frame {frame}")
        return key

    def _dropping(self, key: ConstraintKey) -> dict:
        """The changes that remove a constraint, its area of influence (radius and falloff) and channels."""
        return {("constraint", key): _MISSING, ("radius", key): _MISSING, ("falloff", key): _MISSING,
                ("channels", key): _MISSING}

    def _constraint_json(self, key: ConstraintKey, as_frame: int) -> dict:
        frame, joint, kind = key
        c = {"frame": as_frame, "joint": joint, kind: _to_json(self.shot.constraints[key])}
        if key in self.shot.radii:
            c["radius"] = self.shot.radii[key]
        if key in self.shot.falloffs:
            c["falloff"] = self.shot.falloffs[key]
        if key in self.shot.channels:
            pinned, space = self.shot.channels[key]
            c["channels"], c["space"] = list(pinned), space
        return c

    def _pose_from_json(self, pose: Any) -> Pose:
        if isinstance(pose, dict):
            pose = {k: v for k, v in pose.items() if k != "frame"}
        pose = validated(KeyPose, pose, "pose")
        raise_errors(rotations_errors(pose.rotations, self.skeleton))
        return Pose(tuple(_unit(pose.rotations[n]) for n in self.skeleton.joints), tuple(pose.root_position))

    def _keyframe_json(self, frame: int, as_frame: int) -> dict:
        pose = self.shot.keyframes[frame]
        return {"frame": as_frame, "root_position": list(pose.root_position),
                "rotations": {n: list(q) for n, q in zip(self.skeleton.joints, pose.rotations)}}


def _check_shot(rig: Rig) -> None:
    shot = rig.shot
    validated(ShotFrames, shot.frames, "frames")
    if 0 not in shot.keyframes or shot.frames - 1 not in shot.keyframes:
        raise RequestError("keyframes: the first and the last frame must have a keyframe")


def _unit(q) -> tuple[float, ...]:
    """Unit quaternions are kept bit for bit (keyframes come back exactly as sent)."""
    n = math.sqrt(sum(float(x) ** 2 for x in q))
    return tuple(float(x) for x in q) if abs(n - 1) < 1e-6 else tuple(float(x) / n for x in q)


def _stored(value) -> bool | tuple[float, ...]:
    """A constraint's value as the shot keeps it: a contact's bool, a position's or rotation's tuple."""
    return value if isinstance(value, bool) else tuple(float(v) for v in value)


def _channels(c: ConstraintValues) -> tuple[tuple[int, ...], str] | None:
    """A rotation's pinned channels as the shot keeps them, or None (_MISSING) for a whole rotation."""
    return None if c.channels is None else (tuple(c.channels), c.space)


def _to_json(v):
    return v if isinstance(v, bool) else list(v)


def _project_base(b: Any, skeleton, frames: int) -> tuple[str, Motion] | None:
    """A project's ``base_motion`` ({"take": name, "motion": betweener.motion/1}) as (name, the take)."""
    if b is None:
        return None
    try:
        name = b["take"] if isinstance(b, dict) and isinstance(b.get("take"), str) else None
        if name is None:
            raise ValueError("expected {\"take\": name, \"motion\": betweener.motion/1}")
        return name, parse_base_motion(b.get("motion"), skeleton, frames)
    except (ValueError, TypeError, KeyError) as e:
        raise RequestError(f"base_motion: {e}") from None


def takes_folder(project: str | Path) -> Path:
    """Where the project file ``project`` (``NAME.json``) keeps its imported takes: ``NAME.takes/``."""
    project = Path(project)
    return project.with_name(project.stem + ".takes")


def _take_json(m: Motion) -> dict:
    """A take as its file keeps it: the betweener.motion/1 fields it is read back from, without
    the global positions and contacts that a motion file also carries (recomputed when needed)."""
    return {"format": MOTION_FORMAT, "fps": m.fps, "joints": list(m.skeleton.joints),
            "parents": list(m.skeleton.parents), "rotations": m.local_rotations.tolist(),
            "root_positions": m.root_positions.tolist()}


def _project_takes(listed: Any, folder: Path, skeleton) -> dict[str, Motion]:
    """A project's ``takes`` ([{"name", "file"}], files in ``folder``) as the rig keeps them."""
    if not isinstance(listed, list):
        raise RequestError('takes: expected a list of {"name", "file"}')
    takes = {}
    for i, t in enumerate(listed):
        name, file = (t.get("name"), t.get("file")) if isinstance(t, dict) else (None, None)
        if not isinstance(name, str) or not isinstance(file, str) or not TAKE_FILE.fullmatch(file):
            raise RequestError(f'takes[{i}]: expected {{"name", "file"}} naming a take file of {folder.name}')
        try:
            d = parse_json((folder / file).read_bytes(), file)
            if d.get("joints") != list(skeleton.joints) or d.get("parents") != list(skeleton.parents):
                raise ValueError("the take was made on another skeleton than this model's")
            m = Motion.from_json_dict(d, skeleton)
        except (OSError, ValueError, TypeError, AttributeError) as e:
            raise RequestError(f"takes[{i}]: '{name}' ({folder.name}/{file}): {e}") from None
        raise_errors(magnitude_errors(m.root_positions, f"takes[{i}]"))
        takes[name] = m
    return takes


def _standing_height(sk) -> float:
    """Root height at which the rest pose's lowest joint sits where a planted toe does (4 cm up)."""
    eye = torch.eye(3, dtype=torch.float64).expand(sk.num_joints, 3, 3)
    _, pos = forward_kinematics(eye, torch.zeros(3, dtype=torch.float64), torch.from_numpy(sk.offsets), sk.parents)
    return float(0.04 - pos[:, 1].min())


def continuous_euler(R: torch.Tensor, order: str) -> np.ndarray:
    """Rotation matrices (T, ..., 3, 3) -> Euler angles (T, ..., 3) radians without jumps over time.

    Each rotation has two Euler triples, (a, b, c) and (a + pi, pi - b, c + pi);
    frame by frame this picks the triple, and the multiple of 2 pi of each angle,
    nearest to the previous frame's (request.nearest_euler), so a graph editor
    draws continuous curves. Every curve of the batch (the dimensions after T)
    is its own.
    """
    angles = matrix_to_euler(R.double(), order).numpy()                           # (T, ..., 3)
    if len(angles) < 2:
        return angles
    options = euler_triples(angles)                                                # (2, T, ..., 3)
    # which triple is nearer depends only on which one the frame before took, since turns of
    # 2 pi change no distance: the second wins where it is strictly nearer (the first on a tie)
    cost = np.abs(_wrap(options[None, :, 1:] - options[:, None, :-1])).sum(-1)     # (2 before, 2 now, T - 1, ...)
    second = cost[:, 1] < cost[:, 0]                                                # (2 before, T - 1, ...)
    branch = np.zeros(angles.shape[:-1], dtype=bool)                                # (T, ...)
    for t in range(1, len(angles)):
        branch[t] = np.where(branch[t - 1], second[1, t - 1], second[0, t - 1])
    chosen = np.where(branch[..., None], options[1], options[0])                    # (T, ..., 3)
    # then the turns: each frame within pi of the one before, per angle
    steps = _wrap(np.diff(chosen, axis=0))
    return np.concatenate([chosen[:1], chosen[:1] + np.cumsum(steps, axis=0)])


def _wrap(x: np.ndarray) -> np.ndarray:
    """Angles (radians) less the nearest whole number of turns: into [-pi, pi]."""
    return x - 2 * math.pi * np.round(x / (2 * math.pi))
