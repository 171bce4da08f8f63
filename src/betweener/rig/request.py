"""Requests: ``betweener.request/1`` (contracts.md), validated so that every error names its field.

This module is the one place where keyframes and constraints are validated, for every
way in: a request (:func:`parse_request`), a project (session.Rig.from_project), a rig's
edits (session.Rig's methods), the CLI's ``edit-motion`` and the server's bodies.

- **Types** (pydantic, strict): :data:`Vec3`, :data:`Quat`, :data:`Kind`, :data:`JointName`,
  :data:`Radius`, :data:`Falloff`, :data:`Channels`, :data:`ShotFrames`, and the models :class:`KeyPose`,
  :class:`Keyframe`, :class:`ConstraintValues`, :class:`Constraint` built from them. They check what a value
  is on its own (shape, finite, non-zero, a whole number, no unknown field).
- **Checks against a shot** (:func:`frame_errors`, :func:`joint_errors`,
  :func:`rotations_errors`, :func:`constraint_errors`, :func:`shot_errors`): what depends on
  the skeleton and the shot's length (a joint that exists, a frame inside the shot, a
  contact on a foot, no position on a keyframe frame). Each returns one-line messages
  ``field: reason``, the field prefixed with where it is (``constraints[3].frame``).
- :func:`validated` validates a value as one of the types and raises :class:`RequestError`
  with those messages.

:func:`parse_request` turns a request object into :class:`RequestArrays`:
tensors on the model's skeleton with the constraints as constraints.Masks.
Nothing is half-applied: a request with any error raises
:class:`RequestError` and returns nothing.
"""

from __future__ import annotations

import math
from collections.abc import Container
from dataclasses import dataclass, replace
from functools import cache
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from betweener.core.exact import FALLOFF_SHAPES
from betweener.core.rotations import quaternion_normalize, quaternion_to_matrix
from betweener.core.skeleton import Skeleton
from betweener.models.masks import Masks, keyframe_masks

REQUEST_FORMAT = "betweener.request/1"
MAX_REQUEST_FRAMES = 1000  # with the exact pass, a request at the limits answers in seconds (docs/rig.md)
MAX_SHOT_FRAMES = 1000   # an authoring session's shot (session.Rig)
MAX_CONSTRAINTS = 2000
MAX_NAME = 64            # joint, take and drag names
MAX_CHARACTER_BYTES = 1024 * 1024  # a character's BVH, its rest pose (Rigify's 159-bone metarig: ~20 kB)
MAX_COORDINATE = 1e4     # m: a position (a root, a constraint, a base motion's root) lies within this of the origin
MAX_QUAT_COMPONENT = 1e6  # a quaternion needs no larger numbers to be normalised
KINDS = ("position", "rotation", "contact")


class RequestError(ValueError):
    """A request that cannot be carried out; the message names the field."""


# ---- types -------------------------------------------------------------------

def _numbers(n: int, layout: str):
    def check(v: Any) -> Any:
        v = list(v) if isinstance(v, tuple) else v  # a Python caller's tuple is a JSON list
        if isinstance(v, list) and len(v) != n:
            raise PydanticCustomError("vector_length", "expected {n} numbers {layout}, got {got}",
                                      {"n": n, "layout": layout, "got": len(v)})
        return v
    return BeforeValidator(check)


def _finite(v: list[float]) -> list[float]:
    if not all(math.isfinite(x) for x in v):
        raise PydanticCustomError("finite", "must be finite numbers")
    return v


def _within(limit: float, what: str):
    def check(v: list[float]) -> list[float]:
        if not all(abs(x) <= limit for x in v):
            raise PydanticCustomError("magnitude", "must be numbers within +-{limit} ({what})",
                                      {"limit": f"{limit:g}", "what": what})
        return v
    return AfterValidator(check)


def _nonzero(q: list[float]) -> list[float]:
    if math.sqrt(sum(x * x for x in q)) < 1e-8:
        raise PydanticCustomError("zero_quaternion", "quaternion must not be zero")
    return q


Vec3 = Annotated[list[float], _numbers(3, "[x, y, z]"), AfterValidator(_finite), _within(MAX_COORDINATE, "meters")]
Quat = Annotated[list[float], _numbers(4, "[w, x, y, z]"), AfterValidator(_finite),
                 _within(MAX_QUAT_COMPONENT, "a rotation"), AfterValidator(_nonzero)]
Kind = Literal["position", "rotation", "contact"]
JointName = Annotated[str, Field(max_length=MAX_NAME)]
Name = Annotated[str, Field(max_length=MAX_NAME)]  # a take's name, a drag's id
# area of influence: frames farther than this from a constraint's frame are not changed by it (None: no limit)
Radius = Annotated[int, Field(ge=0, le=MAX_REQUEST_FRAMES)] | None
# how an area of influence fades out: one of exact.falloff's FALLOFF_SHAPES
Falloff = Literal[FALLOFF_SHAPES]
# the Euler order of the graph editor's rotation curves (session.Rig.curve), whose channels a
# rotation constraint may pin one by one
EULER_ORDER = "ZXY"
SHA256_HEX = r"[0-9a-f]{64}"  # a kept glTF character file's name (server/projects.py): its bytes' SHA-256


def euler_triples(angles: np.ndarray) -> np.ndarray:
    """Both Euler triples (2, ..., 3) of the rotations that ``angles`` (..., 3, radians) give:
    (a, b, c) and (a + pi, pi - b, c + pi), each angle up to turns by 2 pi."""
    angles = np.asarray(angles, dtype=np.float64)
    a, b, c = np.moveaxis(angles, -1, 0)
    return np.stack([angles, np.stack([a + math.pi, math.pi - b, c + math.pi], -1)])


def nearest_euler(angles: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Of the Euler triples of each rotation (euler_triples), the one nearest to ``reference``
    (both (..., 3), radians, broadcast): the least sum of absolute differences, the first on a tie."""
    reference = np.asarray(reference, dtype=np.float64)
    turn = 2 * math.pi
    options = euler_triples(angles)                                                  # (2, ..., 3)
    moved = options + turn * np.round((reference - options) / turn)                  # (2, ..., 3)
    cost = np.abs(moved - reference).sum(-1)                                          # (2, ...)
    return np.where((cost[1] < cost[0])[..., None], moved[1], moved[0])


def _unique(v: list[int]) -> list[int]:
    if len(set(v)) != len(v):
        raise PydanticCustomError("unique_channels", "each channel at most once")
    return v


# the Euler channels (indices into EULER_ORDER) a rotation constraint pins; the others stay free
Channels = Annotated[list[Annotated[int, Field(ge=0, le=2)]], Field(min_length=1, max_length=3),
                     AfterValidator(_unique)]
# what a channel's angle is measured against: the world ("global") or the parent joint ("local")
Space = Literal["global", "local"]
ShotFrames = Annotated[int, Field(ge=2, le=MAX_SHOT_FRAMES)]
Fps = Annotated[float, Field(gt=0, le=1000)]


class StrictModel(BaseModel):
    # strict: a string is not a number and 1 is not true; unknown fields are typos
    model_config = ConfigDict(extra="forbid", strict=True)


class CharacterFile(StrictModel):
    """A character as sessions and projects take it (rig/character.py): its BVH file's text and how
    it is read (formats/character.py: ``unit`` in meters per file unit, ``up``, ``rest``), with
    the mapping of the model's joints onto its bones (a ``betweener.character-map/1`` object;
    None: found from names and the hierarchy), and for a character read from a glTF file, the
    SHA-256 by which the projects folder keeps that file (its mesh, for the editor)."""

    source: Name = "character.bvh"
    bvh: Annotated[str, Field(max_length=MAX_CHARACTER_BYTES)]
    unit: Annotated[float, Field(gt=0, le=1e3)] | None = None
    up: Literal["y", "z"] | None = None
    rest: Literal["zero", "first"] = "zero"
    mapping: dict[str, Any] | None = None
    gltf: Annotated[str, Field(pattern=f"^{SHA256_HEX}$")] | None = None


class KeyPose(StrictModel):
    """A full pose: local rotations by joint name and the root's global position."""

    root_position: Vec3
    rotations: dict[JointName, Quat]


class Keyframe(KeyPose):
    frame: int


class ConstraintValues(StrictModel):
    """Constraints on one (frame, joint): a global position, a global rotation, a contact."""

    one_kind: ClassVar[bool] = False  # True: exactly one of the three (an edit sets one constraint)
    frame: int
    joint: JointName
    position: Vec3 | None = None
    rotation: Quat | None = None
    contact: bool | None = None
    # a rotation that pins only these Euler channels, in ``space``; None: the whole rotation
    channels: Channels | None = None
    space: Space = "global"

    @field_validator("channels")
    @classmethod
    def _with_rotation(cls, v: list[int] | None, info: ValidationInfo) -> list[int] | None:
        if v is not None and info.data.get("rotation") is None:
            raise PydanticCustomError("channels_rotation", "channels are only given with a rotation")
        return v

    @model_validator(mode="after")
    def _some_kind(self):
        n = len(self.given())
        if n == 0 or (n > 1 and self.one_kind):
            raise PydanticCustomError("constraint_kinds", "give {which} of position, rotation, contact",
                                      {"which": "exactly one" if self.one_kind else "at least one"})
        return self

    def given(self) -> list[tuple[str, Any]]:
        """(kind, value) of each constraint given, in the order of KINDS."""
        return [(k, getattr(self, k)) for k in KINDS if getattr(self, k) is not None]


class Constraint(ConstraintValues):
    """A request's (and a project's) constraint object. ``falloff`` is the shape of the area of
    influence (exact.falloff): without a ``radius`` it is kept but changes nothing."""

    radius: Radius = None
    falloff: Falloff = "smooth"


class Options(StrictModel):
    exact: bool = False


class ShotContent(StrictModel):
    """What a request and a project both hold: the length, the keyframes and the constraints."""

    frames: int = Field(ge=2, le=MAX_REQUEST_FRAMES)
    keyframes: list[Keyframe] = Field(min_length=2)
    constraints: list[Constraint] = Field(default_factory=list, max_length=MAX_CONSTRAINTS)


class Request(ShotContent):
    format: str
    base_motion: dict[str, Any] | None = None
    options: Options = Field(default_factory=Options)

    @field_validator("format")
    @classmethod
    def _format(cls, v: str) -> str:
        if v != REQUEST_FORMAT:
            raise ValueError(f"expected '{REQUEST_FORMAT}'")
        return v


@cache
def _adapter(kind: Any) -> TypeAdapter:
    if isinstance(kind, type) and issubclass(kind, BaseModel):
        return TypeAdapter(kind)  # a model has its own (strict) config
    return TypeAdapter(kind, config=ConfigDict(strict=True))


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def error_lines(e: ValidationError, name: str = "", model: bool = True) -> list[str]:
    """One ``field: reason`` line for each of (the first ten of) a ValidationError's errors: a
    model's errors name its fields, any other value's are put under ``name``."""
    lines = []
    for err in e.errors()[:10]:
        loc = tuple(err["loc"]) if model and err["loc"] else (name, *err["loc"])
        lines.append(f"{_loc(loc) or name or 'value'}: {err['msg']}")
    return lines


def validated(kind: Any, value: Any, name: str = ""):
    """``value`` validated as ``kind`` (one of this module's types or models, or a list of them);
    RequestError with one ``field: reason`` per error, the fields under ``name`` unless ``kind``
    is a model (whose fields name themselves)."""
    try:
        return _adapter(kind).validate_python(value)
    except ValidationError as e:
        model = isinstance(kind, type) and issubclass(kind, BaseModel)
        raise RequestError("; ".join(error_lines(e, name, model))) from None


def raise_errors(errors: list[str], prefix: str = "") -> None:
    """RequestError listing ``errors`` (up to 20) after ``prefix``, if there are any."""
    if errors:
        raise RequestError(prefix + "; ".join(errors[:20]))


def magnitude_errors(positions: Any, where: str) -> list[str]:
    """An array of positions (m) must lie within MAX_COORDINATE of the origin (a take, a base motion)."""
    worst = float(np.abs(np.asarray(positions, dtype=np.float64)).max(initial=0.0))
    return [] if worst <= MAX_COORDINATE else [f"{where}: {worst:.3g} m is farther than {MAX_COORDINATE:g} m from the origin"]


# ---- checks against a skeleton and a shot ------------------------------------------

def _at(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def frame_errors(frame: int, frames: int, where: str = "") -> list[str]:
    return [] if 0 <= frame < frames else [f"{_at(where, 'frame')}: {frame} is outside 0..{frames - 1}"]


def joint_errors(joint: str, skeleton: Skeleton, where: str = "") -> list[str]:
    return [] if joint in skeleton.joints else [f"{_at(where, 'joint')}: unknown joint '{joint}'"]


def rotations_errors(rotations: dict, skeleton: Skeleton, where: str = "") -> list[str]:
    """A pose's rotations must name every joint of the skeleton, and no other."""
    unknown = sorted(set(rotations) - set(skeleton.joints))
    missing = [n for n in skeleton.joints if n not in rotations]
    return ([f"{_at(where, 'rotations')}: unknown joints {', '.join(unknown)}"] if unknown else []) + \
           ([f"{_at(where, 'rotations')}: missing joints {', '.join(missing)}"] if missing else [])


def constraint_errors(c: ConstraintValues, skeleton: Skeleton, frames: int, keyframes: Container[int],
                      where: str = "") -> list[str]:
    """A constraint on a shot of ``frames`` frames whose keyframes are ``keyframes``: its frame inside
    the shot, and not a keyframe's unless it only gives a contact; a known joint; a contact on a foot."""
    errors = frame_errors(c.frame, frames, where)
    if not errors and c.frame in keyframes and (c.position is not None or c.rotation is not None):
        errors.append(f"{_at(where, 'frame')}: frame {c.frame} is a keyframe, whose whole pose is already given "
                      "(only a contact may be added there)")
    if c.joint not in skeleton.joints:
        return errors + joint_errors(c.joint, skeleton, where)
    if c.contact is not None and skeleton.index(c.joint) not in skeleton.feet:
        feet = ", ".join(skeleton.joints[f] for f in skeleton.feet) or "none"
        errors.append(f"{_at(where, 'contact')}: '{c.joint}' is not a foot (feet: {feet})")
    return errors


def shot_errors(shot: ShotContent, skeleton: Skeleton) -> list[str]:
    """Everything wrong with a shot's keyframes and constraints on ``skeleton``."""
    t, errors, key_of = shot.frames, [], {}
    for k, key in enumerate(shot.keyframes):
        where = f"keyframes[{k}]"
        errors += frame_errors(key.frame, t, where)
        if key.frame in key_of:
            errors.append(f"{where}.frame: frame {key.frame} already has a keyframe (keyframes[{key_of[key.frame]}])")
        key_of[key.frame] = k
        errors += rotations_errors(key.rotations, skeleton, where)
    for end in (0, t - 1):
        if end not in key_of:
            errors.append(f"keyframes: frame {end} must have a keyframe (the first and last frame are required)")
    seen = set()
    for i, con in enumerate(shot.constraints):
        where = f"constraints[{i}]"
        errors += constraint_errors(con, skeleton, t, key_of, where)
        for kind, _ in con.given():
            if (con.frame, con.joint, kind) in seen:
                errors.append(f"{where}.{kind}: a {kind} constraint on {con.joint} at frame {con.frame} is already given")
            seen.add((con.frame, con.joint, kind))
    return errors


# ---- requests ------------------------------------------------------------------

@dataclass(frozen=True)
class ChannelPin:
    """A rotation constraint on some Euler channels only: its target is the request's rotation
    entry at (frame, joint); ``channels`` index EULER_ORDER, measured in ``space``."""

    frame: int
    joint: int
    channels: tuple[int, ...]
    space: str


@dataclass
class RequestArrays:
    """A validated request as tensors (float64) on the model's skeleton.

    Attributes:
        frames: T.
        keyframe_frames: sorted keyframe frame indices (K,).
        keyframe_rotations: (K, J, 4) local quaternions as sent (normalised only if
            they were not unit to 1e-6); keyframe_roots: (K, 3).
        masks: Masks with batch 1 (keyframes set in every mask; constraints added).
        positions: (1, T, J, 3) global position constraint values (0 elsewhere).
        rotations: (1, T, J, 3, 3) global orientation constraint values (identity elsewhere).
        contacts: (1, T, J) contact constraint values (0 elsewhere).
        given_contacts: (1, T, J) bool, the contacts the request gave (keyframes have none of their own).
        radius: (1, T, J, 3) float, the area of influence (frames) of each position, rotation and
            contact entry, in that order on the last axis; inf where the entry has none (or is not given).
        falloff: (1, T, J, 3) int8, the shape of each entry's area of influence, its index in
            exact.FALLOFF_SHAPES (0, smooth, where the entry has none).
        exact: options.exact.
        base_motion: the base motion (motion.Motion with contacts, on the model's skeleton), or None.
        pins: the rotation entries that pin some Euler channels only (ChannelPin); the network is
            not given them, the exact post-pass meets them (inference.post_pass_rows). The other
            rotation entries pin all three.
        post_pass_after: an exact post-pass on another skeleton follows this request's motion (a
            character's, rig/character.py): the network's response is smoothed as with ``exact``
            (response.py), though this request's own post-pass does not run.
    """

    frames: int
    keyframe_frames: list[int]
    keyframe_rotations: torch.Tensor
    keyframe_roots: torch.Tensor
    masks: Masks
    positions: torch.Tensor
    rotations: torch.Tensor
    contacts: torch.Tensor
    given_contacts: torch.Tensor
    radius: torch.Tensor
    falloff: torch.Tensor
    exact: bool
    base_motion: Any
    pins: tuple[ChannelPin, ...] = ()
    post_pass_after: bool = False

    def pinned(self) -> torch.Tensor:
        """(1, T, J) bool: the rotation entries of the channel constraints (``pins``)."""
        out = torch.zeros_like(self.masks.rotation)
        for p in self.pins:
            out[0, p.frame, p.joint] = True
        return out

    def without_pins(self) -> RequestArrays:
        """This request with its channel constraints out of the masks (what the network is given);
        ``pins`` still names them, for the post-pass (inference.post_pass_rows)."""
        m = self.masks
        return replace(self, masks=Masks(m.keyframes, m.position, m.rotation & ~self.pinned(), m.contact))

    def without_limited(self) -> Masks:
        """The masks without the entries that have an area of influence."""
        free = ~torch.isfinite(self.radius)                                    # (1, T, J, 3)
        m = self.masks
        return Masks(m.keyframes, m.position & free[..., 0], m.rotation & free[..., 1], m.contact & free[..., 2])


def parse_request(data: Any, skeleton: Skeleton) -> RequestArrays:
    """Validate a ``betweener.request/1`` object against a skeleton.

    Raises:
        RequestError: naming the first offending fields and why; nothing is
        returned for a request with any error.
    """
    if not isinstance(data, dict):
        raise RequestError(f"request: expected a JSON object, got {type(data).__name__}")
    try:
        req = validated(Request, data, "request")
    except RequestError as e:
        raise RequestError(f"invalid request: {e}") from None
    errors = shot_errors(req, skeleton)
    base = None
    if req.base_motion is not None:
        try:
            base = parse_base_motion(req.base_motion, skeleton, req.frames)
        except (ValueError, TypeError, KeyError) as e:
            errors.append(f"base_motion: {e}")
    raise_errors(errors, "invalid request: ")
    return _request_arrays(req, skeleton, base)


def _request_arrays(req: Request, skeleton: Skeleton, base) -> RequestArrays:
    """A validated request's tensors."""
    t, j = req.frames, skeleton.num_joints
    keys = sorted(req.keyframes, key=lambda k: k.frame)
    key_rot = torch.tensor([[key.rotations[n] for n in skeleton.joints] for key in keys], dtype=torch.float64)
    key_root = torch.tensor([key.root_position for key in keys], dtype=torch.float64)
    frames_k = [key.frame for key in keys]
    masks = keyframe_masks(1, t, j, keyframes=frames_k)
    positions = torch.zeros(1, t, j, 3, dtype=torch.float64)
    rotations = torch.eye(3, dtype=torch.float64).expand(1, t, j, 3, 3).clone()
    contacts = torch.zeros(1, t, j, dtype=torch.float64)
    given_contacts = torch.zeros(1, t, j, dtype=torch.bool)
    radius = torch.full((1, t, j, 3), math.inf, dtype=torch.float64)
    falloff = torch.zeros((1, t, j, 3), dtype=torch.int8)
    pins = []
    for con in req.constraints:
        ji = skeleton.index(con.joint)
        limit = math.inf if con.radius is None else float(con.radius)
        shape = FALLOFF_SHAPES.index(con.falloff)
        if con.position is not None:
            masks.position[0, con.frame, ji] = True
            positions[0, con.frame, ji] = torch.tensor(con.position, dtype=torch.float64)
            radius[0, con.frame, ji, 0] = limit
            falloff[0, con.frame, ji, 0] = shape
        if con.rotation is not None:
            masks.rotation[0, con.frame, ji] = True
            q = quaternion_normalize(torch.tensor(con.rotation, dtype=torch.float64))
            rotations[0, con.frame, ji] = quaternion_to_matrix(q)
            radius[0, con.frame, ji, 1] = limit
            falloff[0, con.frame, ji, 1] = shape
            if con.channels is not None:
                pins.append(ChannelPin(con.frame, ji, tuple(con.channels), con.space))
        if con.contact is not None:
            masks.contact[0, con.frame, ji] = given_contacts[0, con.frame, ji] = True
            contacts[0, con.frame, ji] = float(con.contact)
            radius[0, con.frame, ji, 2] = limit
            falloff[0, con.frame, ji, 2] = shape
    # unit quaternions are kept bit for bit, so that keyframes come back exactly as sent
    norm = key_rot.norm(dim=-1, keepdim=True)
    key_rot = torch.where((norm - 1).abs() < 1e-6, key_rot, key_rot / norm)
    return RequestArrays(t, frames_k, key_rot, key_root, masks, positions, rotations,
                         contacts, given_contacts, radius, falloff, req.options.exact, base, tuple(pins))


def parse_base_motion(d: Any, skeleton: Skeleton, frames: int):
    """A request's base motion (a betweener.motion/1 object) as a Motion on the model's skeleton,
    with contacts (detected where it has none); ValueError, TypeError or KeyError say what is wrong."""
    from betweener.formats.motion import Motion

    if not isinstance(d, dict):
        raise TypeError("expected a betweener.motion/1 object")
    if d.get("joints") != list(skeleton.joints):
        raise ValueError("joints: expected the model's joints, in its order (betweener info)")
    arrays = {}
    for key in ("rotations", "root_positions"):
        if key not in d:
            raise KeyError(f"{key} is missing")
        arrays[key] = np.asarray(d[key], dtype=np.float64)
        if not np.isfinite(arrays[key]).all():
            raise ValueError(f"{key}: every number must be finite")
    raise_errors(magnitude_errors(arrays["root_positions"], "root_positions"))
    if np.abs(arrays["rotations"]).max(initial=0.0) > MAX_QUAT_COMPONENT:
        raise ValueError(f"rotations: numbers within +-{MAX_QUAT_COMPONENT:g} expected")
    if len(arrays["rotations"]) != frames:
        raise ValueError(f"rotations: expected {frames} frames, got {len(arrays['rotations'])}")
    if arrays["rotations"].ndim == 3 and not (np.linalg.norm(arrays["rotations"], axis=-1) > 1e-6).all():
        raise ValueError("rotations: zero quaternion")
    return Motion.from_json_dict(d, skeleton).with_contacts()
