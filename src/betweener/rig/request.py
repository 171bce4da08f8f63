"""Requests: ``betweener.request/1`` (contracts.md), validated so that every error names its field.

:func:`parse_request` turns a request object into :class:`RequestArrays`:
tensors on the model's skeleton with the constraints as constraints.Masks.
Nothing is half-applied: a request with any error raises
:class:`RequestError` and returns nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
import torch
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator

from betweener.core.rotations import quaternion_normalize, quaternion_to_matrix
from betweener.core.skeleton import Skeleton
from betweener.models.masks import Masks, keyframe_masks

REQUEST_FORMAT = "betweener.request/1"
MAX_REQUEST_FRAMES = 10_000
MAX_CONSTRAINTS = 100_000


class RequestError(ValueError):
    """A request that cannot be carried out; the message names the field."""


def _finite(v: list[float]) -> list[float]:
    if not all(math.isfinite(x) for x in v):
        raise ValueError("must be finite numbers")
    return v


def _nonzero(q: list[float]) -> list[float]:
    if math.sqrt(sum(x * x for x in q)) < 1e-8:
        raise ValueError("quaternion must not be zero")
    return q


Vec3 = Annotated[list[float], Field(min_length=3, max_length=3), AfterValidator(_finite)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4), AfterValidator(_finite), AfterValidator(_nonzero)]


class _Strict(BaseModel):
    # strict: a string is not a number and 1 is not true; unknown fields are typos
    model_config = ConfigDict(extra="forbid", strict=True)


class Keyframe(_Strict):
    frame: int
    root_position: Vec3
    rotations: dict[str, Quat]


class Constraint(_Strict):
    frame: int
    joint: str
    position: Vec3 | None = None
    rotation: Quat | None = None
    contact: bool | None = None
    # area of influence: frames farther than this from ``frame`` are not changed by this constraint
    radius: int | None = Field(None, ge=0, le=MAX_REQUEST_FRAMES)


class Options(_Strict):
    exact: bool = False


class Request(_Strict):
    format: str
    frames: int = Field(ge=2, le=MAX_REQUEST_FRAMES)
    keyframes: list[Keyframe] = Field(min_length=2)
    constraints: list[Constraint] = Field(default_factory=list, max_length=MAX_CONSTRAINTS)
    base_motion: dict[str, Any] | None = None
    options: Options = Field(default_factory=Options)

    @field_validator("format")
    @classmethod
    def _format(cls, v: str) -> str:
        if v != REQUEST_FORMAT:
            raise ValueError(f"expected '{REQUEST_FORMAT}'")
        return v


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
        exact: options.exact.
        base_motion: the base motion (motion.Motion with contacts, on the model's skeleton), or None.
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
    exact: bool
    base_motion: Any

    def without_limited(self) -> Masks:
        """The masks without the entries that have an area of influence."""
        free = ~torch.isfinite(self.radius)                                    # (1, T, J, 3)
        m = self.masks
        return Masks(m.keyframes, m.position & free[..., 0], m.rotation & free[..., 1], m.contact & free[..., 2])


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "request"


def parse_request(data: Any, skeleton: Skeleton) -> RequestArrays:
    """Validate a ``betweener.request/1`` object against a skeleton.

    Raises:
        RequestError: naming the first offending fields and why; nothing is
        returned for a request with any error.
    """
    if not isinstance(data, dict):
        raise RequestError(f"request: expected a JSON object, got {type(data).__name__}")
    try:
        req = Request.model_validate(data)
    except ValidationError as e:
        lines = [f"{_loc(err['loc'])}: {err['msg']}" for err in e.errors()[:10]]
        raise RequestError("invalid request: " + "; ".join(lines)) from None
    t, j = req.frames, skeleton.num_joints
    errors = []
    seen_frames = {}
    for k, key in enumerate(req.keyframes):
        where = f"keyframes[{k}]"
        if not 0 <= key.frame < t:
            errors.append(f"{where}.frame: {key.frame} is outside 0..{t - 1}")
        if key.frame in seen_frames:
            errors.append(f"{where}.frame: frame {key.frame} already has a keyframe (keyframes[{seen_frames[key.frame]}])")
        seen_frames[key.frame] = k
        unknown = sorted(set(key.rotations) - set(skeleton.joints))
        missing = [n for n in skeleton.joints if n not in key.rotations]
        if unknown:
            errors.append(f"{where}.rotations: unknown joints {', '.join(unknown)}")
        if missing:
            errors.append(f"{where}.rotations: missing joints {', '.join(missing)}")
    for end in (0, t - 1):
        if end not in seen_frames:
            errors.append(f"keyframes: frame {end} must have a keyframe (the first and last frame are required)")
    seen = set()
    for c_i, con in enumerate(req.constraints):
        where = f"constraints[{c_i}]"
        if not 0 <= con.frame < t:
            errors.append(f"{where}.frame: {con.frame} is outside 0..{t - 1}")
        elif con.frame in seen_frames and (con.position is not None or con.rotation is not None):
            errors.append(f"{where}.frame: frame {con.frame} is a keyframe, whose whole pose is already given "
                          "(only a contact may be added there)")
        if con.joint not in skeleton.joints:
            errors.append(f"{where}.joint: unknown joint '{con.joint}'")
            continue
        kinds = [k for k in ("position", "rotation", "contact") if getattr(con, k) is not None]
        if not kinds:
            errors.append(f"{where}: give at least one of position, rotation, contact")
        if con.contact is not None and skeleton.index(con.joint) not in skeleton.feet:
            feet = ", ".join(skeleton.joints[f] for f in skeleton.feet) or "none"
            errors.append(f"{where}.contact: '{con.joint}' is not a foot (feet: {feet})")
        for kind in kinds:
            if (con.frame, con.joint, kind) in seen:
                errors.append(f"{where}.{kind}: a {kind} constraint on {con.joint} at frame {con.frame} is already given")
            seen.add((con.frame, con.joint, kind))
    base = None
    if req.base_motion is not None:
        try:
            base = parse_base_motion(req.base_motion, skeleton, t)
        except (ValueError, TypeError, KeyError) as e:
            errors.append(f"base_motion: {e}")
    if errors:
        raise RequestError("invalid request: " + "; ".join(errors[:20]))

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
    for con in req.constraints:
        ji = skeleton.index(con.joint)
        limit = math.inf if con.radius is None else float(con.radius)
        if con.position is not None:
            masks.position[0, con.frame, ji] = True
            positions[0, con.frame, ji] = torch.tensor(con.position, dtype=torch.float64)
            radius[0, con.frame, ji, 0] = limit
        if con.rotation is not None:
            masks.rotation[0, con.frame, ji] = True
            q = quaternion_normalize(torch.tensor(con.rotation, dtype=torch.float64))
            rotations[0, con.frame, ji] = quaternion_to_matrix(q)
            radius[0, con.frame, ji, 1] = limit
        if con.contact is not None:
            masks.contact[0, con.frame, ji] = given_contacts[0, con.frame, ji] = True
            contacts[0, con.frame, ji] = float(con.contact)
            radius[0, con.frame, ji, 2] = limit
    # unit quaternions are kept bit for bit, so that keyframes come back exactly as sent
    norm = key_rot.norm(dim=-1, keepdim=True)
    key_rot = torch.where((norm - 1).abs() < 1e-6, key_rot, key_rot / norm)
    return RequestArrays(t, frames_k, key_rot, key_root, masks, positions, rotations,
                         contacts, given_contacts, radius, req.options.exact, base)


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
    if len(arrays["rotations"]) != frames:
        raise ValueError(f"rotations: expected {frames} frames, got {len(arrays['rotations'])}")
    if arrays["rotations"].ndim == 3 and not (np.linalg.norm(arrays["rotations"], axis=-1) > 1e-6).all():
        raise ValueError("rotations: zero quaternion")
    return Motion.from_json_dict(d, skeleton).with_contacts()
