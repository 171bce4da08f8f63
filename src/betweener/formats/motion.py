"""The motion data model and its file formats (BVH, NPZ, ``betweener.motion/1`` JSON).

A :class:`Motion` is a skeleton, local joint rotations as quaternions
(T, J, 4) (w, x, y, z), the root's global positions (T, 3) in meters and a
frame rate; everything global follows by forward kinematics, so bone lengths
are exact by construction.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from betweener.core.contacts import foot_contacts
from betweener.core import kinematics_np
from betweener.core.kinematics import local_to_global
from betweener.core.rotations import (
    axis_angle_to_quaternion,
    quaternion_multiply,
    quaternion_normalize,
    quaternion_to_euler,
    quaternion_to_matrix,
)
from betweener.core.skeleton import Skeleton
from betweener.formats import bvh as bvh_format
from betweener.formats.files import atomic_write
from betweener.formats.jsontext import parse_json

MOTION_FORMAT = "betweener.motion/1"
MAX_FRAMES = 200_000       # a motion file: almost two hours at 30 fps
MAX_JOINTS = 1_000
MAX_ARRAY_BYTES = 1 << 30  # all arrays of an NPZ, as its headers declare them, before any is read
MAX_FPS = 10_000.0
# Position channels of a non-root joint may carry print noise; beyond this
# (meters) they really animate, and fixed offsets would change the motion.
_OFFSET_TOLERANCE = 1e-3


@dataclass(eq=False)
class Motion:
    """A motion on a fixed skeleton.

    Attributes:
        skeleton: the skeleton (offsets in meters).
        local_rotations: (T, J, 4) unit quaternions, each joint in its parent's frame.
        root_positions: (T, 3) global root positions, meters.
        fps: frames per second.
        contacts: (T, len(skeleton.feet)) foot contact labels in [0, 1], or None.
    """

    skeleton: Skeleton
    local_rotations: np.ndarray
    root_positions: np.ndarray
    fps: float
    contacts: np.ndarray | None = None

    def __post_init__(self):
        self.local_rotations = np.asarray(self.local_rotations, dtype=np.float64)
        self.root_positions = np.asarray(self.root_positions, dtype=np.float64)
        t, j = self.num_frames, self.skeleton.num_joints
        if self.local_rotations.shape != (t, j, 4):
            raise ValueError(f"local_rotations: expected ({t}, {j}, 4), got {self.local_rotations.shape}")
        if self.root_positions.shape != (t, 3):
            raise ValueError(f"root_positions: expected ({t}, 3), got {self.root_positions.shape}")
        if self.contacts is not None:
            self.contacts = np.asarray(self.contacts, dtype=np.float64)
            if self.contacts.shape != (t, len(self.skeleton.feet)):
                raise ValueError(f"contacts: expected ({t}, {len(self.skeleton.feet)}), got {self.contacts.shape}")
        if not 0 < self.fps <= MAX_FPS:
            raise ValueError(f"fps: must be in (0, {MAX_FPS:g}], got {self.fps}")
        if t > MAX_FRAMES:
            raise ValueError(f"frames: at most {MAX_FRAMES}, got {t}")
        for name in ("local_rotations", "root_positions", "contacts"):
            value = getattr(self, name)
            if value is not None and not np.isfinite(value).all():
                raise ValueError(f"{name}: holds a number that is not finite")
        if not np.isfinite(self.skeleton.offsets).all():
            raise ValueError("offsets: hold a number that is not finite")

    @property
    def num_frames(self) -> int:
        return self.local_rotations.shape[0]

    def global_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Global orientations (T, J, 4) quaternions and positions (T, J, 3) meters (by the NumPy
        twin of the kinematics: every live reply and curve asks for them, and on arrays this small
        torch's per-call cost was most of the time)."""
        sk = self.skeleton
        grot, gpos = kinematics_np.forward_kinematics(kinematics_np.quaternion_to_matrix(self.local_rotations),
                                                      self.root_positions, sk.offsets, tuple(sk.parents))
        return kinematics_np.matrix_to_quaternion(grot), gpos

    def with_contacts(self) -> "Motion":
        """This motion with contact labels detected from its foot motion (if it has none)."""
        if self.contacts is not None or not self.skeleton.feet:
            return self
        _, gpos = self.global_transforms()
        return Motion(self.skeleton, self.local_rotations, self.root_positions, self.fps,
                      foot_contacts(gpos, self.skeleton, self.fps))

    # ---- BVH -----------------------------------------------------------------

    @classmethod
    def from_bvh(cls, data: bvh_format.Bvh, source: str = "BVH") -> "Motion":
        """Convert a parsed BVH (already in meters) to a motion.

        Joints without rotation channels get the identity. The root's position
        channels give the root positions; other joints' position channels are
        read as fixed bone offsets (their first frame); if they animate by more
        than 1 mm the motion cannot be held with fixed bones, and a ValueError
        names the joint. A root that sits at the origin with identity rotation
        on every frame and has a single child (the Bandai-Namco ``joint_Root``)
        is dropped, so its child becomes the root.
        """
        t, j = data.num_frames, len(data.names)
        if t == 0:
            raise ValueError(f"{source}: the motion has no frames")
        rot = np.zeros((t, j, 4))
        rot[..., 0] = 1.0
        for i in range(j):
            if any(c.endswith("rotation") for c in data.channels[i]):
                rot[:, i] = channel_rotations(np.deg2rad(data.rotations_deg(i)), data.rotation_order(i))
        positions = [data.positions(i) for i in range(j)]
        root_pos = positions[0] if positions[0] is not None else data.offsets[:1]
        static_root = (
            j > 1 and [int(p) for p in data.parents].count(0) == 1
            and np.abs(root_pos).max() < 1e-9 and np.abs(rot[:, 0, 1:]).max() < 1e-9
        )
        first = 1 if static_root else 0  # the new root
        offsets = data.offsets[first:].copy()
        for i in range(first + 1, j):
            pos = positions[i]
            if pos is None:
                continue
            drift = np.abs(pos - pos[0]).max()
            if drift > _OFFSET_TOLERANCE:
                raise ValueError(f"{source}: joint '{data.names[i]}' has position channels that move by "
                                 f"up to {drift:.4g} m; only the root may translate (bones have fixed lengths)")
            offsets[i - first] = pos[0]
        root = positions[first]
        root_positions = np.broadcast_to(offsets[0], (t, 3)).copy() if root is None else root.copy()
        offsets[0] = 0.0  # the root is placed by root_positions alone
        names = list(data.names[first:])
        parents = [int(p) - first for p in data.parents[first:]]
        parents[0] = -1
        rot = rot[:, first:]
        skeleton = Skeleton.from_hierarchy(names, parents, offsets)
        return cls(skeleton, rot, root_positions, 1.0 / data.frame_time)

    def to_bvh(self, order: str = "ZXY") -> bvh_format.Bvh:
        """This motion as a BVH: 6 channels on the root, 3 rotation channels elsewhere."""
        order = order.upper()
        sk = self.skeleton
        euler = np.rad2deg(quaternion_to_euler(torch.from_numpy(self.local_rotations), order).numpy())
        rot_names = tuple(f"{a}rotation" for a in order)
        channels = [("Xposition", "Yposition", "Zposition") + rot_names] + [rot_names] * (sk.num_joints - 1)
        motion = np.concatenate([self.root_positions, euler.reshape(self.num_frames, -1)], axis=1)
        leaves = {i: np.zeros(3) for i in range(sk.num_joints) if not sk.children(i)}
        offsets = sk.offsets.copy()
        return bvh_format.Bvh(list(sk.joints), np.asarray(sk.parents, dtype=np.int64), offsets, channels,
                              leaves, 1.0 / self.fps, motion)

    # ---- NPZ -----------------------------------------------------------------

    def to_npz(self, path: str | os.PathLike) -> None:
        """Write the motion with its global quantities (see the README for the fields)."""
        grot, gpos = self.global_transforms()
        arrays = dict(
            global_positions=gpos, global_rotations=grot, local_rotations=self.local_rotations,
            root_positions=self.root_positions, parents=np.asarray(self.skeleton.parents, dtype=np.int64),
            joints=np.asarray(self.skeleton.joints), offsets=self.skeleton.offsets,
            feet=np.asarray(self.skeleton.feet, dtype=np.int64), fps=np.float64(self.fps),
        )
        if self.contacts is not None:
            arrays["contacts"] = self.contacts
        atomic_write(path, lambda f: np.savez(f, **arrays))

    @classmethod
    def from_npz(cls, path: str | os.PathLike) -> "Motion":
        """Read a motion NPZ (to_npz); its arrays' sizes are checked from their headers first."""
        _check_npz_sizes(path)
        with np.load(path, allow_pickle=False) as z:
            missing = {"local_rotations", "root_positions", "parents", "joints", "offsets", "fps"} - set(z.files)
            if missing:
                raise ValueError(f"{path}: not a betweener motion file, missing {', '.join(sorted(missing))}")
            joints = _names(z["joints"].tolist(), "joints")
            skeleton = Skeleton.from_hierarchy(joints, _integers(z["parents"].tolist(), "parents", len(joints)),
                                               z["offsets"])
            if "feet" in z.files:
                feet = _integers(z["feet"].tolist(), "feet", None)
                skeleton = Skeleton(skeleton.joints, skeleton.parents, skeleton.offsets, tuple(feet), skeleton.mirror)
            contacts = z["contacts"] if "contacts" in z.files else None
            fps = z["fps"]
            if fps.shape != () or fps.dtype.kind not in "fiu":
                raise ValueError(f"fps: expected one number, got an array of shape {fps.shape}")
            return cls(skeleton, z["local_rotations"], z["root_positions"], float(fps), contacts)

    # ---- betweener.motion/1 --------------------------------------------------

    def to_json_dict(self, lists: bool = True, transforms=None) -> dict:
        """The ``betweener.motion/1`` object (contacts detected if the motion has none).

        With ``lists=False`` the arrays stay numpy arrays, for a serializer that
        writes them directly (orjson), which is several times faster.
        ``transforms`` may pass ``global_transforms()`` when already computed.
        """
        motion = self.with_contacts()
        _, gpos = transforms if transforms is not None else motion.global_transforms()
        contacts = motion.contacts if motion.contacts is not None else np.zeros((self.num_frames, 0))
        arrays = {"root_positions": self.root_positions, "rotations": self.local_rotations, "positions": gpos,
                  "contacts": contacts}
        return {
            "format": MOTION_FORMAT,
            "fps": self.fps,
            "joints": list(self.skeleton.joints),
            "parents": list(self.skeleton.parents),
            **{k: v.tolist() if lists else v for k, v in arrays.items()},
        }

    @classmethod
    def from_json_dict(cls, d: dict, skeleton: Skeleton | None = None) -> "Motion":
        """Read a ``betweener.motion/1`` object; a wrong field is a ValueError naming it.

        The format carries no offsets: they come from ``skeleton`` when given,
        otherwise they are recovered from the first frame's positions.
        """
        if not isinstance(d, dict):
            raise ValueError(f"motion: expected a {MOTION_FORMAT} object, got {type(d).__name__}")
        if d.get("format") != MOTION_FORMAT:
            raise ValueError(f"format: expected '{MOTION_FORMAT}', got {str(d.get('format'))[:64]!r}")
        joints = _names(d.get("joints"), "joints")
        parents = _integers(d.get("parents"), "parents", len(joints))
        frames = len(d["rotations"]) if isinstance(d.get("rotations"), list) else -1
        rot = _array(d.get("rotations"), "rotations", (frames, len(joints), 4))
        root = _array(d.get("root_positions"), "root_positions", (frames, 3))
        if skeleton is None:
            pos = torch.from_numpy(_array(d.get("positions"), "positions", (frames, len(joints), 3))[0])
            skeleton = Skeleton.from_hierarchy(joints, parents, np.zeros((len(joints), 3)))  # checks the tree
            grot = local_to_global(quaternion_to_matrix(quaternion_normalize(torch.from_numpy(rot[0]))), parents)
            offsets = np.zeros((len(parents), 3))
            for j, p in enumerate(parents):
                if p >= 0:
                    offsets[j] = (grot[p].T @ (pos[j] - pos[p])).numpy()
            skeleton = Skeleton.from_hierarchy(joints, parents, offsets)
        contacts = d.get("contacts")
        contacts = _array(contacts, "contacts", (frames, len(skeleton.feet))) if contacts else None
        fps = d.get("fps")
        if isinstance(fps, bool) or not isinstance(fps, (int, float)):
            raise ValueError(f"fps: expected a number, got {type(fps).__name__}")
        norms = np.linalg.norm(rot, axis=-1, keepdims=True)
        if not (norms > 1e-6).all():
            raise ValueError("rotations: a quaternion of length zero")
        return cls(skeleton, rot / norms, root, float(fps), contacts)


def _names(value, field: str) -> list[str]:
    if not isinstance(value, list) or not value or not all(isinstance(n, str) and 0 < len(n) <= 256 for n in value):
        raise ValueError(f"{field}: expected a list of 1 to {MAX_JOINTS} joint names")
    if len(value) > MAX_JOINTS:
        raise ValueError(f"{field}: at most {MAX_JOINTS} joints, got {len(value)}")
    return value


def _integers(value, field: str, count: int | None) -> list[int]:
    if not isinstance(value, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in value):
        raise ValueError(f"{field}: expected a list of integers")
    if count is not None and len(value) != count:
        raise ValueError(f"{field}: expected {count} entries, got {len(value)}")
    return value


def _array(value, field: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (-1: any length up to MAX_FRAMES), or a ValueError."""
    if not isinstance(value, list):
        raise ValueError(f"{field}: expected an array of shape {shape}")
    if not 0 < len(value) <= MAX_FRAMES:
        raise ValueError(f"{field}: expected 1 to {MAX_FRAMES} frames, got {len(value)}")
    try:
        array = np.asarray(value, dtype=np.float64)
    except (ValueError, TypeError):
        raise ValueError(f"{field}: expected an array of numbers of shape {shape}") from None
    if array.ndim != len(shape) or any(n not in (-1, m) for n, m in zip(shape, array.shape)):
        raise ValueError(f"{field}: expected shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{field}: holds a number that is not finite")
    return array


def _check_npz_sizes(path: str | os.PathLike) -> None:
    """Refuse an NPZ whose arrays would not fit the limits, from their headers alone: a small
    compressed file can declare gigabytes."""
    try:
        with zipfile.ZipFile(path) as z:
            total = 0
            for info in z.infolist():
                with z.open(info) as f:
                    read_header = (np.lib.format.read_array_header_1_0 if np.lib.format.read_magic(f) == (1, 0)
                                   else np.lib.format.read_array_header_2_0)
                    shape, _, dtype = read_header(f)
                total += int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
                if total > MAX_ARRAY_BYTES:
                    raise ValueError(f"{path}: its arrays would take more than {MAX_ARRAY_BYTES >> 20} MB")
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        if isinstance(e, ValueError) and str(e).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not an NPZ file ({str(e).splitlines()[0][:120] if str(e) else 'unreadable'})") from None


def channel_rotations(angles: np.ndarray, axes: str) -> np.ndarray:
    """BVH rotation channels (T, k) radians about ``axes`` (k letters, file
    order) -> quaternions (T, 4): the product of the elementary rotations in
    that order, so any number of channels (one, two, three or more) reads right."""
    q = torch.zeros(angles.shape[0], 4, dtype=torch.float64)
    q[:, 0] = 1.0
    for k, axis in enumerate(axes):
        v = torch.zeros(angles.shape[0], 3, dtype=torch.float64)
        v[:, "XYZ".index(axis)] = torch.from_numpy(angles[:, k])
        q = quaternion_multiply(q, axis_angle_to_quaternion(v))
    return q.numpy()


def load_motion(path: str | os.PathLike, unit: str | float = "cm") -> Motion:
    """Read a motion from .bvh (in ``unit``), .npz or .json (betweener.motion/1); a file that is
    not a valid motion is a one-line ValueError naming it."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".bvh", ".npz", ".json"):
        raise ValueError(f"{path}: unknown motion format '{suffix}' (expected .bvh, .npz or .json)")
    try:
        if suffix == ".bvh":
            return Motion.from_bvh(bvh_format.read_bvh(path, unit=unit), source=str(path))
        if suffix == ".npz":
            return Motion.from_npz(path)
        return Motion.from_json_dict(parse_json(path.read_bytes(), str(path)))
    except FileNotFoundError:
        raise
    except (ValueError, TypeError, KeyError, IndexError) as e:  # the readers check fields; this is their net
        message = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(message if message.startswith(str(path)) else f"{path}: {message}") from None


def save_motion(motion: Motion, path: str | os.PathLike, unit: str | float = "cm", order: str = "ZXY") -> None:
    """Write a motion as .bvh (in ``unit``), .npz or .json (betweener.motion/1)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        bvh_format.write_bvh(motion.to_bvh(order), path, unit=unit)
    elif suffix == ".npz":
        motion.to_npz(path)
    elif suffix == ".json":
        text = json.dumps(motion.to_json_dict())
        atomic_write(path, text)
    else:
        raise ValueError(f"{path}: unknown motion format '{suffix}' (expected .bvh, .npz or .json)")
