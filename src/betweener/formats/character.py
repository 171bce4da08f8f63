"""Characters: a skeleton of one's own read from a BVH, its rest pose, and the bone-mapping file.

A :class:`Character` is the skeleton of any BVH (its joint names, hierarchy, rest offsets and
rest pose) in the project's world: Y up, meters. The file may be in any unit (``unit``:
"m", "cm", "mm", "in", meters per unit, or None to guess from the rest pose's height: 1 to
2.5 m tall reads as meters, 100 to 250 as centimeters, 39 to 98 as inches) and Y or Z up
(``up``, or None: the axis nearest to hips -> head in the rest pose, see core/mapping.py).

- **The rest pose** is the zero-rotation pose of the hierarchy (``rest="zero"``, a file's
  usual T-pose or A-pose), or the file's first frame (``rest="first"``, for files whose
  zero pose is not a standing pose, like Bandai-Namco's, whose bones all lie along x).
- **Axes.** Only the root changes: a Z-up file's root rotation R becomes ``C @ R`` and its
  position p becomes ``C @ p``, C the turn (x, y, z) -> (x, z, -y) (a quarter turn about x;
  the file's -Y front becomes +Z). Every other joint keeps the file's own local frame and
  local rotations, so keyframes and results hold the character's local rotations as its
  file does, and offsets are the file's, in meters.
- Like ``betweener convert``, a static root at the origin with one child (Bandai-Namco's
  ``joint_Root``) is dropped, and non-root position channels are fixed offsets.

The mapping file (``betweener.character-map/1``, :func:`mapping_dict`, :func:`read_mapping`)
names, for each of the model's joints, the character's bone that plays it, or null where
the character has none.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from betweener.core.kinematics import forward_kinematics
from betweener.core.mapping import MappingError, find_roles
from betweener.core.rotations import (
    matrix_to_quaternion,
    quaternion_multiply,
    quaternion_to_euler,
    quaternion_to_matrix,
)
from betweener.core.skeleton import Skeleton
from betweener.formats import bvh as bvh_format
from betweener.formats.files import atomic_write
from betweener.formats.gltf import gltf_character_file
from betweener.formats.jsontext import parse_json
from betweener.formats.motion import Motion

MAP_FORMAT = "betweener.character-map/1"
RESTS = ("zero", "first")
UPS = ("y", "z")
# file axes -> Y-up world, per up axis: Z up turns a quarter about x, (x, y, z) -> (x, z, -y)
AXES = {"y": np.eye(3), "z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])}
# (meters per unit, tallest, shortest rest height in that unit) tried in order by the unit guess
_UNIT_GUESSES = (("m", 0.8, 3.0), ("cm", 80.0, 300.0), ("in", 31.5, 79.9))


@dataclass(frozen=True, eq=False)
class Character:
    """A character's skeleton in the Y-up, meter world.

    Attributes:
        skeleton: names, parents, offsets (J, 3) meters in each parent's own frame (the file's).
        rest_rotations: (J, 4) local rest rotations (w, x, y, z); the root's holds the axis change.
        rest_root: (3,) the root's rest position, Y-up meters.
        end_sites: {joint: (3,) end-site offset, meters, in the joint's frame}.
        unit: meters per file unit; up: the file's up axis, "y" or "z".
        bvh: the file as read (its channel layout is kept when writing back); first: how many
            joints of it were dropped at the top (0, or 1 for a static root).
        source: the file's name; text: the file's text; rest: how its rest pose was read
            (RESTS): what a project keeps to read the character again (rig/character.py).
    """

    skeleton: Skeleton
    rest_rotations: np.ndarray
    rest_root: np.ndarray
    end_sites: dict
    unit: float
    up: str
    bvh: bvh_format.Bvh
    first: int
    source: str = "character"
    text: str = ""
    rest: str = "zero"

    @property
    def axes(self) -> np.ndarray:
        """(3, 3) file axes -> Y-up world."""
        return AXES[self.up]

    def rest_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Rest-pose global rotations (J, 3, 3) and positions (J, 3), Y-up meters."""
        g, p = forward_kinematics(quaternion_to_matrix(torch.from_numpy(self.rest_rotations)),
                                  torch.from_numpy(self.rest_root), torch.from_numpy(self.skeleton.offsets),
                                  self.skeleton.parents)
        return g.numpy(), p.numpy()

    def with_feet(self, feet: tuple[int, int]) -> Character:
        """This character with ``feet`` (left, right) as the joints that carry contacts."""
        sk = self.skeleton
        skeleton = Skeleton(sk.joints, sk.parents, sk.offsets, tuple(feet), sk.mirror)
        return replace(self, skeleton=skeleton)


def _rest_pose(motion: Motion, rest: str) -> tuple[np.ndarray, np.ndarray]:
    """Local rest rotations (J, 4) and root position (3,), in the file's axes and units."""
    if rest not in RESTS:
        raise ValueError(f"rest: expected one of {', '.join(RESTS)}, got {rest!r}")
    if rest == "first":
        return motion.local_rotations[0].copy(), motion.root_positions[0].copy()
    q = np.zeros((motion.skeleton.num_joints, 4))
    q[:, 0] = 1.0
    return q, motion.root_positions[0].copy()


def _global_rest(motion: Motion, q: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sk = motion.skeleton
    g, p = forward_kinematics(quaternion_to_matrix(torch.from_numpy(q)), torch.from_numpy(root),
                              torch.from_numpy(sk.offsets), sk.parents)
    return g.numpy(), p.numpy()


def _end_sites(bvh: bvh_format.Bvh, first: int) -> dict[int, np.ndarray]:
    return {int(j) - first: np.asarray(o, dtype=np.float64) for j, o in bvh.end_sites.items() if int(j) >= first}


def guess_unit(height: float, source: str) -> float:
    """Meters per file unit for a human-sized rest pose ``height`` (file units) tall."""
    for unit, low, high in _UNIT_GUESSES:
        if low <= height <= high:
            return bvh_format.unit_scale(unit)
    raise ValueError(f"{source}: cannot guess the unit of a rest pose {height:g} units tall (a person is 1 to "
                     "2.5 m: 100 to 250 cm, 39 to 98 in); pass --unit")


def _file_up(motion: Motion, q: np.ndarray, root: np.ndarray, ends: dict, source: str) -> tuple[str, float]:
    """The file's up axis and its rest pose's height along it, from the hierarchy (hips -> head)."""
    g, p = _global_rest(motion, q, root)
    world_ends = {j: g[j] @ e for j, e in ends.items()}
    sk = motion.skeleton
    try:
        _, up = find_roles(sk.joints, sk.parents, p, world_ends)
    except MappingError as e:
        raise ValueError(f"{source}: cannot find hips and head to tell the up axis ({e}); pass --up") from None
    for name, axis in (("y", np.array([0.0, 1.0, 0.0])), ("z", np.array([0.0, 0.0, 1.0]))):
        if np.allclose(up, axis):
            return name, float(np.ptp(p @ axis))
    raise ValueError(f"{source}: in its rest pose the head is above the hips along {up.tolist()}, not +Y or +Z; "
                     "pass --up, or --rest first if the zero-rotation pose is not a standing pose")


def read_character(path: str | Path, unit: str | float | None = None, up: str | None = None,
                   rest: str = "zero") -> Character:
    """A character from a BVH file (any skeleton; module docstring for ``unit``, ``up`` and ``rest``),
    or from a glTF/GLB file's skin (formats/gltf.py: meters, Y up, its nodes' rest pose)."""
    if Path(path).suffix.lower() in (".glb", ".gltf"):
        f, _ = gltf_character_file(Path(path).read_bytes(), Path(path).name)
        return read_character_text(f["bvh"], str(path), f["unit"], f["up"], f["rest"])
    return read_character_text(Path(path).read_text(), str(path), unit, up, rest)


def read_character_text(text: str, source: str, unit: str | float | None = None, up: str | None = None,
                        rest: str = "zero") -> Character:
    """A character from a BVH file's text (read_character)."""
    raw = bvh_format.parse_bvh(text, source=source, unit=1.0)  # file units: the unit may still be guessed
    # a character is its hierarchy and rest pose: the first frame is all its motion that counts
    raw = bvh_format.Bvh(raw.names, raw.parents, raw.offsets, raw.channels, raw.end_sites, raw.frame_time,
                         raw.motion[:1])
    motion = Motion.from_bvh(raw, source)
    first = raw.num_joints - motion.skeleton.num_joints
    q, root = _rest_pose(motion, rest)
    ends = _end_sites(raw, first)
    if up is None:
        up, height = _file_up(motion, q, root, ends, source)
    elif up not in UPS:
        raise ValueError(f"up: expected one of {', '.join(UPS)}, got {up!r}")
    else:
        height = float(np.ptp(_global_rest(motion, q, root)[1] @ AXES[up][1]))
    scale = guess_unit(height, source) if unit is None else bvh_format.unit_scale(unit)
    sk = motion.skeleton
    skeleton = Skeleton.from_hierarchy(sk.joints, sk.parents, sk.offsets * scale)
    turn = matrix_to_quaternion(torch.from_numpy(AXES[up]))
    rest_q = q.copy()
    rest_q[0] = quaternion_multiply(turn, torch.from_numpy(q[0])).numpy()
    raw_m = bvh_format.Bvh(raw.names, raw.parents, raw.offsets * scale, raw.channels,
                           {j: np.asarray(o) * scale for j, o in raw.end_sites.items()}, raw.frame_time, raw.motion)
    return Character(skeleton, rest_q, AXES[up] @ root * scale, {j: e * scale for j, e in ends.items()}, scale, up,
                     raw_m, first, source, text, rest)


def read_character_take(character: Character, text: str, source: str, unit: str | float | None = None) -> Motion:
    """A take of the character's own skeleton (BVH text in its file's axes; lengths in ``unit``,
    default the character's) in the Y-up meter world: local rotations with the root's turned
    into Y up, root positions in meters. ValueError if its hierarchy is not the character's."""
    raw = bvh_format.parse_bvh(text, source=source, unit=1.0)
    m = Motion.from_bvh(raw, source)
    sk = character.skeleton
    if m.skeleton.joints != sk.joints or tuple(m.skeleton.parents) != tuple(sk.parents):
        raise ValueError(f"the skeleton of '{source}' ({m.skeleton.num_joints} joints: "
                         f"{', '.join(m.skeleton.joints[:3])}, ...) is not the character's ({sk.num_joints} "
                         f"joints: {', '.join(sk.joints[:3])}, ...)")
    scale = character.unit if unit is None else bvh_format.unit_scale(unit)
    q = m.local_rotations.copy()
    q[:, 0] = quaternion_multiply(matrix_to_quaternion(torch.from_numpy(character.axes)),
                                  torch.from_numpy(q[:, 0])).numpy()
    return Motion(sk, q, m.root_positions @ character.axes.T * scale, m.fps)


def _joint_channels(bvh: bvh_format.Bvh, j: int, root: bool) -> tuple[str, ...]:
    """The file's channels of joint j where they hold three rotations (and, on the root, three
    positions); else its position channels and ZXY rotations, so that any rotation can be written."""
    ch = tuple(bvh.channels[j])
    pos = tuple(c for c in ch if c.endswith("position"))
    if root and len(pos) != 3:
        pos, ch = ("Xposition", "Yposition", "Zposition"), ()
    if sum(c.endswith("rotation") for c in ch) == 3:
        return ch
    return pos + ("Zrotation", "Xrotation", "Yrotation")


def character_bvh(character: Character, local_rotations: np.ndarray, root_positions: np.ndarray,
                  fps: float) -> bvh_format.Bvh:
    """A motion of the character (local rotations (T, J, 4) with the root's in the Y-up world, root
    positions (T, 3) Y-up meters) as a BVH in the file's own axes and layout (lengths in meters:
    write it with ``unit=character.unit``)."""
    raw, first = character.bvh, character.first
    t = local_rotations.shape[0]
    q = torch.from_numpy(np.array(local_rotations, dtype=np.float64))
    back = matrix_to_quaternion(torch.from_numpy(character.axes.T.copy()))
    q[:, 0] = quaternion_multiply(back, q[:, 0])              # the root's rotation in the file's axes
    root = root_positions @ character.axes                     # (T, 3): C^T p, row-wise
    names, parents = list(raw.names), np.asarray(raw.parents, dtype=np.int64)
    channels, columns = [], []
    for k in range(len(names)):
        ch = _joint_channels(raw, k, k == first) if k >= first else tuple(raw.channels[k])
        channels.append(ch)
        values = np.zeros((t, len(ch)))
        if k >= first:
            j = k - first
            order = "".join(c[0] for c in ch if c.endswith("rotation"))
            euler = np.rad2deg(quaternion_to_euler(q[:, j], order).numpy())
            where = root if j == 0 else np.broadcast_to(character.skeleton.offsets[j], (t, 3))
            r = 0
            for i, c in enumerate(ch):
                if c.endswith("rotation"):
                    values[:, i], r = euler[:, r], r + 1
                else:
                    values[:, i] = where[:, "XYZ".index(c[0])]
        columns.append(values)
    return bvh_format.Bvh(names, parents, raw.offsets.copy(), channels, dict(raw.end_sites), 1.0 / fps,
                          np.concatenate(columns, axis=1))


def write_character_bvh(character: Character, path: str | Path, local_rotations: np.ndarray,
                        root_positions: np.ndarray, fps: float) -> Path:
    """Write a motion of the character as a BVH in its own unit, axes and channel layout."""
    return bvh_format.write_bvh(character_bvh(character, local_rotations, root_positions, fps), path,
                                unit=character.unit)


# ---- the mapping file --------------------------------------------------------

def mapping_dict(mapping: dict[str, str | None], model_joints, source: str) -> dict:
    """The ``betweener.character-map/1`` object of a mapping {model joint: character bone or None}."""
    return {"format": MAP_FORMAT, "character": source,
            "joints": {m: mapping.get(m) for m in model_joints},
            "rule": "a character bone named nowhere here follows its parent: it keeps its rest local rotation; "
                    "a model joint mapped to null is one the character lacks"}


def read_mapping(path: str | Path, character: Character, model_joints) -> dict[str, str | None]:
    """A mapping file, checked against the character and the model: ValueError names the field."""
    return mapping_from_dict(parse_json(Path(path).read_bytes(), str(path)), character, model_joints, str(path))


def mapping_from_dict(d, character: Character, model_joints, src: str) -> dict[str, str | None]:
    """A ``betweener.character-map/1`` object (mapping_dict), checked as read_mapping does."""
    if not isinstance(d, dict) or d.get("format") != MAP_FORMAT:
        raise ValueError(f"{src}: format: expected '{MAP_FORMAT}'")
    joints = d.get("joints")
    if not isinstance(joints, dict):
        raise ValueError(f"{src}: joints: expected an object {{model joint: character bone or null}}")
    errors = [f"joints.{m}: not a joint of the model (its joints: {', '.join(model_joints)})"
              for m in joints if m not in model_joints]
    errors += [f"joints.{m}: missing (give the character's bone, or null where it has none)"
               for m in model_joints if m not in joints]
    bones = set(character.skeleton.joints)
    for m, b in joints.items():
        if b is not None and (not isinstance(b, str) or b not in bones):
            errors.append(f"joints.{m}: {b!r} is not a bone of {character.source}")
    used = [b for b in joints.values() if b is not None]
    errors += [f"joints: bone {b!r} plays two joints" for b in sorted(set(used)) if used.count(b) > 1]
    if errors:
        raise ValueError(f"{src}: " + "; ".join(errors))
    return {m: joints[m] for m in model_joints}


def write_mapping(path: str | Path, mapping: dict[str, str | None], model_joints, source: str) -> Path:
    atomic_write(path, json.dumps(mapping_dict(mapping, model_joints, source), indent=2) + "\n")
    return Path(path)
