"""Windows of motion: batches of equal length, canonical, optionally mirrored.

A window is T consecutive frames of one take (T drawn from 10 to 30, one T
per batch so a batch stacks), or, for coarse-to-fine generation of long
shots, T samples a stride s > 1 apart (sample i at frame round(i s); one s
per batch). Windows are canonicalised: the root is moved
to the origin of the ground plane (its height is kept) and the whole window
is turned about Y so that the character faces +Z at the first frame. Facing
is ``cross(left_hip - right_hip, up)``, from the joints under the root that
lead to the feet.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from betweener.core.rotations import (
    matrix_to_quaternion,
    quaternion_apply,
    quaternion_invert,
    quaternion_multiply,
    quaternion_to_matrix,
)
from betweener.core.skeleton import Skeleton

MIN_FRAMES, MAX_FRAMES = 10, 30


@dataclass
class Windows:
    """A batch of windows of equal length T (all tensors on one device).

    Rotations are unit quaternions (w, x, y, z); ``*_matrices`` give matrices.

    Attributes:
        local_rotations: (B, T, J, 4) rotation of each joint in its parent's frame.
        root_positions: (B, T, 3) meters.
        positions: (B, T, J, 3) global joint positions, meters.
        rotations: (B, T, J, 4) global joint orientations.
        contacts: (B, T, J) foot contact labels (0 on joints that are not feet).
        offsets: (B, J, 3) bone offsets, meters.
        stride: frames of the take between two samples (1: consecutive frames).
    """

    local_rotations: torch.Tensor
    root_positions: torch.Tensor
    positions: torch.Tensor
    rotations: torch.Tensor
    contacts: torch.Tensor
    offsets: torch.Tensor
    stride: float = 1.0

    def to(self, device) -> "Windows":
        """The same windows on ``device``."""
        return Windows(*(getattr(self, f).to(device) for f in ("local_rotations", "root_positions", "positions",
                                                               "rotations", "contacts", "offsets")), self.stride)

    def strides(self) -> torch.Tensor:
        """(B,) the stride of each window, as the model takes it."""
        return torch.full((self.positions.shape[0],), float(self.stride), device=self.positions.device)

    @property
    def shape(self) -> tuple[int, int, int]:
        b, t, j = self.positions.shape[:3]
        return b, t, j

    def rotation_matrices(self) -> torch.Tensor:
        """(B, T, J, 3, 3) global orientations."""
        return quaternion_to_matrix(self.rotations)

    def local_rotation_matrices(self) -> torch.Tensor:
        """(B, T, J, 3, 3) local rotations."""
        return quaternion_to_matrix(self.local_rotations)


def sample_frames(samples: int, stride: float) -> torch.Tensor:
    """(T,) the frames, from 0, of ``samples`` samples ``stride`` frames apart (rounded)."""
    return torch.round(torch.arange(samples, dtype=torch.float64) * stride).long()


def strided_span(samples: int, stride: float) -> int:
    """Frames of the take that ``samples`` samples ``stride`` apart cover."""
    return int(sample_frames(samples, stride)[-1]) + 1


def _select(w: Windows, index: torch.Tensor) -> Windows:
    return Windows(w.local_rotations[index], w.root_positions[index], w.positions[index], w.rotations[index],
                   w.contacts[index], w.offsets[index], w.stride)


def facing_joints(skeleton: Skeleton) -> tuple[int, int] | None:
    """(left, right) joints under the root on the way to the feet: the hips."""
    if len(skeleton.feet) < 2:
        return None
    out = []
    for foot in skeleton.feet[:2]:
        j = foot
        while skeleton.parents[j] > 0:
            j = skeleton.parents[j]
        out.append(j)
    return (out[0], out[1]) if out[0] != out[1] else None


def facing_turn(positions: torch.Tensor, root_rotation: torch.Tensor, skeleton: Skeleton) -> torch.Tensor:
    """The yaw (...) that turns a pose to face +Z, from its joint positions (..., J, 3)
    (facing is cross(left hip - right hip, up)) or, for a skeleton without two
    legs, from the root's orientation (..., 4) (its z axis)."""
    pair = facing_joints(skeleton)
    if pair is None:
        forward = quaternion_apply(root_rotation, torch.tensor([0.0, 0.0, 1.0]).to(positions))
    else:
        across = positions[..., pair[0], :] - positions[..., pair[1], :]
        forward = torch.stack([-across[..., 2], torch.zeros_like(across[..., 0]), across[..., 0]], -1)
    return -torch.atan2(forward[..., 0], forward[..., 2])


def canonicalize(w: Windows, skeleton: Skeleton) -> Windows:
    """Move and turn windows so that frame 0 has the root over the origin facing +Z."""
    yaw = facing_turn(w.positions[:, 0], w.rotations[:, 0, 0], skeleton)  # (B,)
    b, t, j = w.shape
    # One turn per window, so both the positions and the quaternions are turned
    # by a batched matrix product: far cheaper than elementwise products here.
    turn = yaw_matrix(yaw).to(w.positions)                                     # (B, 3, 3)
    origin = w.root_positions[:, :1] * torch.tensor([1.0, 0.0, 1.0]).to(w.positions)  # (B, 1, 3)
    positions = ((w.positions.reshape(b, t * j, 3) - origin) @ turn.transpose(1, 2)).view(b, t, j, 3)
    root = (w.root_positions - origin) @ turn.transpose(1, 2)                   # (B, T, 3)
    left = _left_multiplication(yaw_quaternion(yaw).to(w.rotations)).transpose(1, 2)  # (B, 4, 4)
    rotations = (w.rotations.reshape(b, t * j, 4) @ left).view(b, t, j, 4)
    local = w.local_rotations.clone()
    local[:, :, 0] = w.local_rotations[:, :, 0] @ left
    return Windows(local, root, positions, rotations, w.contacts, w.offsets, w.stride)


def yaw_quaternion(angle: torch.Tensor) -> torch.Tensor:
    """Rotations about +Y by ``angle`` (...,) radians -> quaternions (..., 4)."""
    half = angle / 2
    zero = torch.zeros_like(angle)
    return torch.stack([torch.cos(half), zero, torch.sin(half), zero], -1)


def _left_multiplication(p: torch.Tensor) -> torch.Tensor:
    """(..., 4) -> (..., 4, 4) matrices L with L @ q = p * q (Hamilton product)."""
    w, x, y, z = p.unbind(-1)
    return torch.stack([w, -x, -y, -z, x, w, -z, y, y, z, w, -x, z, -y, x, w], -1).view(*p.shape[:-1], 4, 4)


def yaw_matrix(angle: torch.Tensor) -> torch.Tensor:
    """Rotations about +Y by ``angle`` (...,) radians -> (..., 3, 3)."""
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([c, z, s, z, o, z, -s, z, c], dim=-1).view(*angle.shape, 3, 3)


_REFLECTIONS = torch.tensor([[-1.0, 1, 1], [1, -1, 1], [1, 1, -1], [-1, -1, -1]])


def mirror_reflections(skeleton: Skeleton, local_rotations: torch.Tensor) -> torch.Tensor:
    """Per-joint reflections (J, 3) (diagonal signs) that mirror this skeleton's motion.

    Mirroring across the world YZ plane (x -> -x) swaps left and right joints
    and maps each global orientation R_j to ``M R_m(j) N_j``, with M = diag(-1,
    1, 1) and N_j a reflection of the joint's own frame. N_j must map the
    offsets of j's children onto those of m(j)'s children, so that forward
    kinematics of the mirrored rotations gives the mirrored positions. Where
    the children leave a choice (leaves, a single child on an axis), the
    reflection is chosen that keeps the mirrored local rotations closest, on
    average, to the real ones in ``local_rotations`` (N, J, 3, 3) — some
    frames of real motion. N_m(j) = N_j, so mirroring twice is the identity.
    """
    offsets = torch.as_tensor(skeleton.offsets, dtype=torch.float32)
    lrot = local_rotations.to(torch.float32)
    mean_local = lrot.mean(0)  # (J, 3, 3)
    mirror, parents = skeleton.mirror, skeleton.parents
    chosen = torch.ones(skeleton.num_joints, 3)
    m_axis = torch.tensor([-1.0, 1.0, 1.0])
    for j in range(skeleton.num_joints):
        if mirror[j] < j:
            chosen[j] = chosen[mirror[j]]
            continue
        kids = skeleton.children(j)
        fit = torch.stack([sum((n * offsets[c] - offsets[mirror[c]]).norm() for c in kids) if kids
                           else torch.tensor(0.0) for n in _REFLECTIONS])
        best = fit.min()
        candidates = [k for k in range(len(_REFLECTIONS)) if fit[k] <= best + 1e-4]
        left = chosen[parents[j]] if parents[j] >= 0 else m_axis
        mirrored = [left[:, None] * mean_local[mirror[j]] * _REFLECTIONS[k][None, :] for k in candidates]
        score = [(m - mean_local[j]).norm() for m in mirrored]
        chosen[j] = _REFLECTIONS[candidates[int(torch.stack(score).argmin())]]
    return chosen


def mirror_windows(w: Windows, skeleton: Skeleton, reflections: torch.Tensor) -> Windows:
    """Mirror windows left/right across the world YZ plane (see mirror_reflections).

    Global orientations become ``M R_m(j) N_j = (M R_m(j) M)(M N_j)``: the
    first factor flips the quaternion's y and z, the second is a fixed
    half turn (or the identity) per joint. Positions are the mirror joints'
    reflected positions; local rotations follow from the global ones.
    """
    perm = list(skeleton.mirror)
    flip = torch.tensor([1.0, 1.0, -1.0, -1.0]).to(w.rotations)
    m_axis = torch.tensor([-1.0, 1.0, 1.0])
    fixed = matrix_to_quaternion(torch.diag_embed(m_axis * reflections.cpu())).to(w.rotations)  # (J, 4)
    grot = quaternion_multiply(w.rotations[..., perm, :] * flip, fixed)
    parents = [max(p, 0) for p in skeleton.parents]
    local = quaternion_multiply(quaternion_invert(grot[..., parents, :]), grot)
    local[..., 0, :] = grot[..., 0, :]
    x_flip = m_axis.to(w.positions)
    return Windows(local, w.root_positions * x_flip, w.positions[..., perm, :] * x_flip, grot,
                   w.contacts[..., perm], w.offsets, w.stride)
