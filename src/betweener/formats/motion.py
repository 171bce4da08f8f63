"""The motion data model and its file formats (BVH, NPZ, ``betweener.motion/1`` JSON).

A :class:`Motion` is a skeleton, local joint rotations as quaternions
(T, J, 4) (w, x, y, z), the root's global positions (T, 3) in meters and a
frame rate; everything global follows by forward kinematics, so bone lengths
are exact by construction.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from betweener.core.contacts import foot_contacts
from betweener.core.kinematics import forward_kinematics, local_to_global
from betweener.core.rotations import (
    axis_angle_to_quaternion,
    matrix_to_quaternion,
    quaternion_multiply,
    quaternion_normalize,
    quaternion_to_euler,
    quaternion_to_matrix,
)
from betweener.core.skeleton import Skeleton
from betweener.formats import bvh as bvh_format
from betweener.formats.files import atomic_write

MOTION_FORMAT = "betweener.motion/1"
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
        if not self.fps > 0:
            raise ValueError(f"fps: must be positive, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return self.local_rotations.shape[0]

    def global_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Global orientations (T, J, 4) quaternions and positions (T, J, 3) meters."""
        lrot = quaternion_to_matrix(torch.from_numpy(self.local_rotations))
        grot, gpos = forward_kinematics(
            lrot, torch.from_numpy(self.root_positions), torch.from_numpy(self.skeleton.offsets),
            self.skeleton.parents)
        return matrix_to_quaternion(grot).numpy(), gpos.numpy()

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
        with np.load(path, allow_pickle=False) as z:
            missing = {"local_rotations", "root_positions", "parents", "joints", "offsets", "fps"} - set(z.files)
            if missing:
                raise ValueError(f"{path}: not a betweener motion file, missing {', '.join(sorted(missing))}")
            skeleton = Skeleton.from_hierarchy([str(n) for n in z["joints"]], z["parents"].tolist(), z["offsets"])
            if "feet" in z.files:
                skeleton = Skeleton(skeleton.joints, skeleton.parents, skeleton.offsets,
                                    tuple(z["feet"].tolist()), skeleton.mirror)
            contacts = z["contacts"] if "contacts" in z.files else None
            return cls(skeleton, z["local_rotations"], z["root_positions"], float(z["fps"]), contacts)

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
        """Read a ``betweener.motion/1`` object.

        The format carries no offsets: they come from ``skeleton`` when given,
        otherwise they are recovered from the first frame's positions.
        """
        if d.get("format") != MOTION_FORMAT:
            raise ValueError(f"format: expected '{MOTION_FORMAT}', got {d.get('format')!r}")
        rot = quaternion_normalize(torch.tensor(d["rotations"], dtype=torch.float64))
        root = np.asarray(d["root_positions"], dtype=np.float64)
        parents = [int(p) for p in d["parents"]]
        if skeleton is None:
            pos = torch.tensor(d["positions"], dtype=torch.float64)[0]
            grot = local_to_global(quaternion_to_matrix(rot[0]), parents)
            offsets = np.zeros((len(parents), 3))
            for j, p in enumerate(parents):
                if p >= 0:
                    offsets[j] = (grot[p].T @ (pos[j] - pos[p])).numpy()
            skeleton = Skeleton.from_hierarchy(d["joints"], parents, offsets)
        contacts = np.asarray(d["contacts"], dtype=np.float64) if d.get("contacts") else None
        return cls(skeleton, rot.numpy(), root, float(d["fps"]), contacts)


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
    """Read a motion from .bvh (in ``unit``), .npz or .json (betweener.motion/1)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return Motion.from_bvh(bvh_format.read_bvh(path, unit=unit), source=str(path))
    if suffix == ".npz":
        return Motion.from_npz(path)
    if suffix == ".json":
        return Motion.from_json_dict(json.loads(path.read_text()))
    raise ValueError(f"{path}: unknown motion format '{suffix}' (expected .bvh, .npz or .json)")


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
