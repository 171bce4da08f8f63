"""Training windows from a prepared cache, the model's features, and the initial guess.

A window is T consecutive frames of one take (T drawn from 10 to 30, one T
per batch so a batch stacks). Windows are canonicalised: the root is moved
to the origin of the ground plane (its height is kept) and the whole window
is turned about Y so that the character faces +Z at the first frame. Facing
is ``cross(left_hip - right_hip, up)``, from the joints under the root that
lead to the feet.

Features follow the paper (section 3.1): per node (t, j) the global position
(3), the global orientation in 6D (6) and the contact label (1, feet only;
0 elsewhere). The initial guess interpolates each joint's known values over
time: lerp of positions, slerp of orientations, and contact 0.5 where
unknown on a foot.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .constraints import Masks
from .kinematics import forward_kinematics
from .rotations import matrix_to_quaternion, matrix_to_rotation_6d, quaternion_slerp, quaternion_to_matrix
from .skeleton import Skeleton

FEATURES = 10  # position 3 + 6D orientation 6 + contact 1
MIN_FRAMES, MAX_FRAMES = 10, 30


@dataclass
class Windows:
    """A batch of windows of equal length T (all tensors on one device).

    Attributes:
        local_rotations: (B, T, J, 3, 3) rotation of each joint in its parent's frame.
        root_positions: (B, T, 3) meters.
        positions: (B, T, J, 3) global joint positions, meters.
        rotations: (B, T, J, 3, 3) global joint orientations.
        contacts: (B, T, J) foot contact labels (0 on joints that are not feet).
        offsets: (B, J, 3) bone offsets, meters.
    """

    local_rotations: torch.Tensor
    root_positions: torch.Tensor
    positions: torch.Tensor
    rotations: torch.Tensor
    contacts: torch.Tensor
    offsets: torch.Tensor

    @property
    def shape(self) -> tuple[int, int, int]:
        b, t, j = self.positions.shape[:3]
        return b, t, j


def features(positions: torch.Tensor, rotations: torch.Tensor, contacts: torch.Tensor) -> torch.Tensor:
    """(B, T, J, 3), (B, T, J, 3, 3), (B, T, J) -> node features (B, T, J, 10)."""
    return torch.cat([positions, matrix_to_rotation_6d(rotations), contacts[..., None]], dim=-1)


def _known_neighbours(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For a (B, T, J) mask whose first and last frames are set: the previous and
    next known frame of every entry (B, T, J) and the blend weight towards the next."""
    t = mask.shape[1]
    frames = torch.arange(t, device=mask.device).view(1, t, 1).expand_as(mask)
    prev = torch.where(mask, frames, torch.zeros_like(frames)).cummax(dim=1).values
    nxt = torch.where(mask, frames, torch.full_like(frames, t - 1)).flip(1).cummin(dim=1).values.flip(1)
    span = (nxt - prev).clamp(min=1)
    weight = (frames - prev).to(torch.float32) / span
    return prev, nxt, weight


def interpolate_positions(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Lerp each joint's known positions over time.

    Args:
        values: (B, T, J, C) with the known values at ``mask``; other entries are ignored.
        mask: (B, T, J) bool, true on every joint of the first and last frame.
    """
    prev, nxt, w = _known_neighbours(mask)
    c = values.shape[-1]
    a = values.gather(1, prev[..., None].expand(*prev.shape, c))
    b = values.gather(1, nxt[..., None].expand(*nxt.shape, c))
    return a + (b - a) * w[..., None].to(values.dtype)


def interpolate_rotations(rotations: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Slerp each joint's known orientations (B, T, J, 3, 3) over time; see interpolate_positions."""
    prev, nxt, w = _known_neighbours(mask)
    q = matrix_to_quaternion(rotations)  # (B, T, J, 4)
    a = q.gather(1, prev[..., None].expand(*prev.shape, 4))
    b = q.gather(1, nxt[..., None].expand(*nxt.shape, 4))
    return quaternion_to_matrix(quaternion_slerp(a, b, w[..., None].to(q.dtype)))


def initial_guess(positions: torch.Tensor, rotations: torch.Tensor, contacts: torch.Tensor,
                  masks: Masks, feet: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The paper's initial motion: known values kept, the rest interpolated.

    Values at unmasked entries are ignored, so constraint values (perturbed or
    not) are passed in place of the truth at masked entries. Returns positions
    (B, T, J, 3), orientations (B, T, J, 3, 3) and contacts (B, T, J): known
    contacts kept, 0.5 where unknown on a foot, 0 on every other joint.
    """
    pos = interpolate_positions(positions, masks.position)
    rot = interpolate_rotations(rotations, masks.rotation)
    is_foot = torch.zeros(contacts.shape[-1], dtype=torch.bool, device=contacts.device)
    is_foot[list(feet)] = True
    contact = torch.where(masks.contact, contacts, torch.full_like(contacts, 0.5))
    contact = torch.where(is_foot, contact, torch.zeros_like(contact))
    return pos, rot, contact


class MotionCache:
    """One split of a prepared cache (see prepare.py), held in memory as tensors."""

    def __init__(self, folder: str | Path, split: str):
        folder = Path(folder)
        index_path = folder / "index.json"
        if not index_path.exists():
            raise FileNotFoundError(f"{folder}: no index.json; run 'betweener prepare' first")
        self.index = json.loads(index_path.read_text())
        self.skeleton = Skeleton.from_dict(self.index["skeleton"])
        self.fps = float(self.index["fps"])
        self.split = split
        with np.load(folder / f"{split}.npz", allow_pickle=False) as z:
            self.local_rotations = torch.from_numpy(z["local_rotations"])  # (N, J, 4)
            self.root_positions = torch.from_numpy(z["root_positions"])    # (N, 3)
            contacts = torch.from_numpy(z["contacts"].astype(np.float32))  # (N, F)
            self.take_starts = torch.from_numpy(z["take_starts"])
            self.take_lengths = torch.from_numpy(z["take_lengths"])
            self.take_offsets = torch.from_numpy(z["take_offsets"])        # (K, J, 3)
            self.take_names = [str(n) for n in z["take_names"]]
        n, j = self.local_rotations.shape[:2]
        self.contacts = torch.zeros(n, j)
        if self.skeleton.feet:
            self.contacts[:, list(self.skeleton.feet)] = contacts
        self.frame_take = torch.repeat_interleave(torch.arange(len(self.take_starts)), self.take_lengths)
        self._starts: dict[int, torch.Tensor] = {}

    @property
    def num_frames(self) -> int:
        return len(self.root_positions)

    def window_starts(self, frames: int) -> torch.Tensor:
        """Every first frame at which a window of ``frames`` fits inside one take."""
        if frames not in self._starts:
            ends = self.take_starts + self.take_lengths
            starts = [torch.arange(s, e - frames + 1) for s, e in zip(self.take_starts.tolist(), ends.tolist())
                      if e - s >= frames]
            self._starts[frames] = torch.cat(starts) if starts else torch.zeros(0, dtype=torch.long)
        return self._starts[frames]

    def windows(self, starts: torch.Tensor, frames: int, mirror: torch.Tensor | None = None,
                reflections: torch.Tensor | None = None) -> Windows:
        """Canonicalised windows of ``frames`` frames at the given start frames (B,).

        ``mirror`` (B,) bool mirrors the chosen windows left/right using the
        per-joint ``reflections`` of :func:`mirror_reflections`.
        """
        idx = starts[:, None] + torch.arange(frames)  # (B, T)
        lrot = quaternion_to_matrix(self.local_rotations[idx])  # (B, T, J, 3, 3)
        root = self.root_positions[idx]                        # (B, T, 3)
        contacts = self.contacts[idx]                          # (B, T, J)
        offsets = self.take_offsets[self.frame_take[starts]]   # (B, J, 3)
        if mirror is not None and bool(mirror.any()):
            if reflections is None:
                raise ValueError("mirroring needs the skeleton's reflections (see mirror_reflections)")
            m_lrot, m_root, m_contacts = mirror_local(lrot, root, contacts, self.skeleton, reflections)
            pick = mirror.view(-1, 1, 1)
            lrot = torch.where(pick[..., None, None], m_lrot, lrot)
            root = torch.where(pick, m_root, root)
            contacts = torch.where(pick, m_contacts, contacts)
        return canonicalize(lrot, root, contacts, offsets, self.skeleton)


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


def canonicalize(local_rotations: torch.Tensor, root_positions: torch.Tensor, contacts: torch.Tensor,
                 offsets: torch.Tensor, skeleton: Skeleton) -> Windows:
    """Move and turn windows so that frame 0 has the root over the origin facing +Z."""
    grot, gpos = forward_kinematics(local_rotations, root_positions, offsets[:, None], skeleton.parents)
    pair = facing_joints(skeleton)
    if pair is None:  # no legs to tell left from right: use the root's own z axis
        forward = grot[:, 0, 0, :, 2]
    else:
        across = gpos[:, 0, pair[0]] - gpos[:, 0, pair[1]]
        forward = torch.linalg.cross(across, torch.tensor([0.0, 1.0, 0.0]).to(across).expand_as(across))
    yaw = torch.atan2(forward[:, 0], forward[:, 2])  # (B,)
    turn = yaw_matrix(-yaw)                          # (B, 3, 3)
    origin = root_positions[:, 0] * torch.tensor([1.0, 0.0, 1.0]).to(root_positions)
    turn_t = turn[:, None, None]                     # (B, 1, 1, 3, 3)
    positions = (turn_t @ (gpos - origin[:, None, None])[..., None])[..., 0]
    rotations = turn_t @ grot
    root = (turn[:, None] @ (root_positions - origin[:, None])[..., None])[..., 0]
    lrot = local_rotations.clone()
    lrot[:, :, 0] = turn[:, None] @ local_rotations[:, :, 0]
    return Windows(lrot, root, positions, rotations, contacts, offsets)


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


def mirror_local(local_rotations: torch.Tensor, root_positions: torch.Tensor, contacts: torch.Tensor,
                 skeleton: Skeleton, reflections: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mirror (..., T, J, 3, 3) local rotations, (..., T, 3) root positions and
    (..., T, J) contacts left/right (see mirror_reflections)."""
    m_axis = torch.tensor([-1.0, 1.0, 1.0]).to(reflections)
    parent_sign = torch.stack([reflections[p] if p >= 0 else m_axis for p in skeleton.parents])  # (J, 3)
    signs = (parent_sign[:, :, None] * reflections[:, None, :]).to(local_rotations)  # (J, 3, 3)
    perm = list(skeleton.mirror)
    lrot = local_rotations[..., perm, :, :] * signs
    root = root_positions * m_axis.to(root_positions)
    return lrot, root, contacts[..., perm]


class WindowSampler:
    """Random canonicalised training windows from a cache.

    Each batch draws one length uniformly in [min_frames, max_frames] and
    start frames uniformly among the windows of that length that fit inside
    a take; with ``mirror`` each window is mirrored with probability 0.5.
    """

    def __init__(self, cache: MotionCache, batch_size: int = 32, min_frames: int = MIN_FRAMES,
                 max_frames: int = MAX_FRAMES, mirror: bool = False, seed: int = 0):
        if not 2 <= min_frames <= max_frames:
            raise ValueError(f"window lengths: need 2 <= min_frames <= max_frames, got {min_frames}, {max_frames}")
        if len(cache.window_starts(min_frames)) == 0:
            raise ValueError(f"{cache.split}: no take has {min_frames} frames")
        self.cache, self.batch_size = cache, batch_size
        self.min_frames, self.max_frames = min_frames, max_frames
        self.generator = torch.Generator().manual_seed(seed)
        self.reflections = None
        if mirror:
            sample = quaternion_to_matrix(cache.local_rotations[:: max(1, cache.num_frames // 4000)].double())
            self.reflections = mirror_reflections(cache.skeleton, sample)
        self.mirror = mirror

    def sample(self) -> Windows:
        g = self.generator
        frames = int(torch.randint(self.min_frames, self.max_frames + 1, (1,), generator=g))
        while len(self.cache.window_starts(frames)) == 0:
            frames -= 1
        valid = self.cache.window_starts(frames)
        starts = valid[torch.randint(len(valid), (self.batch_size,), generator=g)]
        mirror = torch.rand(self.batch_size, generator=g) < 0.5 if self.mirror else None
        return self.cache.windows(starts, frames, mirror, self.reflections)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
