"""Training windows from a prepared cache, the model's features, and the initial guess.

A window is T consecutive frames of one take (T drawn from 10 to 30, one T
per batch so a batch stacks), or, for coarse-to-fine generation of long
shots, T samples a stride s > 1 apart (sample i at frame round(i s); one s
per batch). Windows are canonicalised: the root is moved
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
from .rotations import (matrix_to_quaternion, quaternion_apply, quaternion_invert, quaternion_multiply,
                        quaternion_normalize, quaternion_slerp, quaternion_to_matrix, quaternion_to_rotation_6d)
from .skeleton import Skeleton

FEATURES = 10  # position 3 + 6D orientation 6 + contact 1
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


def features(positions: torch.Tensor, rotations: torch.Tensor, contacts: torch.Tensor) -> torch.Tensor:
    """Positions (B, T, J, 3), global orientations as quaternions (B, T, J, 4)
    and contacts (B, T, J) -> node features (B, T, J, 10)."""
    out = positions.new_empty(*positions.shape[:-1], FEATURES)  # filling in place beats cat here
    out[..., :3] = positions
    out[..., 3:9] = quaternion_to_rotation_6d(rotations)
    out[..., 9] = contacts
    return out


def _known_neighbours(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For a (B, T, J) mask whose first and last frames are set: the previous and
    next known frame of every entry (B, T, J) and the blend weight towards the next."""
    t = mask.shape[1]
    frames = torch.arange(t, device=mask.device).view(1, t, 1).expand(mask.shape)  # (B, T, J)
    known = mask.long()
    # a table of each joint's known frames, in order, read at the rank of every
    # entry: linear in T like a running maximum, and unlike cummax it exports to ONNX
    rank = known.cumsum(dim=1) - 1                      # known frames up to t, minus one; >= 0 as frame 0 is known
    table = torch.zeros_like(known).scatter_add(1, rank, frames * known)  # (B, T, J): the k-th known frame at k
    prev = table.gather(1, rank)
    nxt = table.gather(1, rank + 1 - known)             # an unknown entry's next known frame exists: T-1 is known
    weight = (frames - prev).to(torch.float32) / (nxt - prev).clamp(min=1).to(torch.float32)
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
    """Slerp each joint's known orientations (B, T, J, 4) over time; see interpolate_positions."""
    prev, nxt, w = _known_neighbours(mask)
    a = rotations.gather(1, prev[..., None].expand(*prev.shape, 4))
    b = rotations.gather(1, nxt[..., None].expand(*nxt.shape, 4))
    return quaternion_slerp(a, b, w[..., None].to(rotations.dtype))


def initial_guess(positions: torch.Tensor, rotations: torch.Tensor, contacts: torch.Tensor,
                  masks: Masks, feet: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The paper's initial motion: known values kept, the rest interpolated.

    Values at unmasked entries are ignored, so constraint values (perturbed or
    not) are passed in place of the truth at masked entries. Takes and
    returns positions (B, T, J, 3), global orientations as quaternions
    (B, T, J, 4) and contacts (B, T, J): known contacts kept, 0.5 where
    unknown on a foot, 0 on every other joint.
    """
    pos = interpolate_positions(positions, masks.position)
    rot = interpolate_rotations(rotations, masks.rotation)
    is_foot = torch.zeros(contacts.shape[-1], dtype=torch.bool, device=contacts.device)
    is_foot[list(feet)] = True
    contact = torch.where(masks.contact, contacts, torch.full_like(contacts, 0.5))
    contact = torch.where(is_foot, contact, torch.zeros_like(contact))
    return pos, rot, contact


def base_guess(positions: torch.Tensor, rotations: torch.Tensor, contacts: torch.Tensor, masks: Masks,
               base_positions: torch.Tensor, base_rotations: torch.Tensor, base_contacts: torch.Tensor,
               feet: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """SKEL-Betweener*'s initial motion: known values kept, the base motion elsewhere.

    Same shapes and conventions as initial_guess; the base motion is given as
    global positions (B, T, J, 3), orientations (B, T, J, 4) and contacts (B, T, J).
    """
    pos = torch.where(masks.position[..., None], positions, base_positions.to(positions.dtype))
    rot = torch.where(masks.rotation[..., None], rotations, base_rotations.to(rotations.dtype))
    is_foot = torch.zeros(contacts.shape[-1], dtype=torch.bool, device=contacts.device)
    is_foot[list(feet)] = True
    contact = torch.where(masks.contact, contacts, base_contacts.to(contacts.dtype))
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
            if "local_rotations_q15" in z:  # a packed cache (pack_cache)
                self.local_rotations = unpack_quaternions(z["local_rotations_largest"], z["local_rotations_q15"])
            else:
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
        # global quantities once for the whole split, so windows need no forward kinematics
        self.rotations, self.positions = _global_frames(self.local_rotations, self.root_positions,
                                                        self.take_offsets[self.frame_take], self.skeleton)
        self._starts: dict[int, torch.Tensor] = {}

    @property
    def num_frames(self) -> int:
        return len(self.root_positions)

    def window_starts(self, frames: int) -> torch.Tensor:
        """Every first frame at which a window of ``frames`` fits inside one take."""
        if frames not in self._starts:
            left = (self.take_starts + self.take_lengths)[self.frame_take] - torch.arange(self.num_frames)
            self._starts[frames] = (left >= frames).nonzero()[:, 0]  # frames left in the take, this one included
        return self._starts[frames]

    def windows(self, starts: torch.Tensor, frames: int, mirror: torch.Tensor | None = None,
                reflections: torch.Tensor | None = None, stride: float = 1.0) -> Windows:
        """Canonicalised windows of ``frames`` samples at the given start frames (B,),
        sample i at frame ``start + round(i * stride)`` (see :func:`strided_span`).

        ``mirror`` (B,) bool mirrors the chosen windows left/right using the
        per-joint ``reflections`` of :func:`mirror_reflections`.
        """
        idx = starts[:, None] + sample_frames(frames, stride)  # (B, T)
        w = Windows(self.local_rotations[idx], self.root_positions[idx], self.positions[idx],
                    self.rotations[idx], self.contacts[idx], self.take_offsets[self.frame_take[starts]], stride)
        if mirror is not None and bool(mirror.any()):
            if reflections is None:
                raise ValueError("mirroring needs the skeleton's reflections (see mirror_reflections)")
            chosen = mirror.nonzero()[:, 0]
            m = mirror_windows(_select(w, chosen), self.skeleton, reflections)
            for name in ("local_rotations", "root_positions", "positions", "rotations", "contacts"):
                getattr(w, name)[chosen] = getattr(m, name)
        return canonicalize(w, self.skeleton)


def sample_frames(samples: int, stride: float) -> torch.Tensor:
    """(T,) the frames, from 0, of ``samples`` samples ``stride`` frames apart (rounded)."""
    return torch.round(torch.arange(samples, dtype=torch.float64) * stride).long()


def strided_span(samples: int, stride: float) -> int:
    """Frames of the take that ``samples`` samples ``stride`` apart cover."""
    return int(sample_frames(samples, stride)[-1]) + 1


def pack_quaternions(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit quaternions (..., 4) -> ("smallest three") the index of the largest component (...,)
    uint8 and the other three (..., 3) int16 in units of 2^-15 / sqrt(2), of the sign that makes
    the largest positive: under 1e-4 rad of error anywhere, 180-degree turns included."""
    largest = np.abs(q).argmax(-1)
    q = q * np.where(np.take_along_axis(q, largest[..., None], -1) < 0, -1.0, 1.0)
    keep = np.ones(q.shape, dtype=bool)
    np.put_along_axis(keep, largest[..., None], False, -1)
    others = q[keep].reshape(*q.shape[:-1], 3)
    return largest.astype(np.uint8), np.round(others * np.sqrt(2) * 32767).astype(np.int16)


def unpack_quaternions(largest: np.ndarray, others: np.ndarray) -> torch.Tensor:
    """Inverse of pack_quaternions -> unit quaternions (..., 4) float32."""
    small = others.astype(np.float64) / (np.sqrt(2) * 32767)
    big = np.sqrt(np.clip(1 - (small * small).sum(-1), 0, None))
    q = np.zeros((*others.shape[:-1], 4))
    keep = np.ones(q.shape, dtype=bool)
    np.put_along_axis(keep, largest[..., None].astype(np.int64), False, -1)
    q[keep] = small.reshape(-1)
    np.put_along_axis(q, largest[..., None].astype(np.int64), big[..., None], -1)
    return quaternion_normalize(torch.from_numpy(q)).float()


def pack_cache(src: str | Path, dst: str | Path, splits=("train", "validation")) -> int:
    """Copy a prepared cache's ``splits`` into ``dst`` with 16-bit quaternions, compressed (a cache
    that travels: a third of the size, read by MotionCache as the original). Returns its bytes."""
    src, dst = Path(src), Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    (dst / "index.json").write_text((src / "index.json").read_text())
    for split in splits:
        with np.load(src / f"{split}.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k != "local_rotations"}
            arrays["local_rotations_largest"], arrays["local_rotations_q15"] = pack_quaternions(z["local_rotations"])
        np.savez_compressed(dst / f"{split}.npz", **arrays)
    return sum(f.stat().st_size for f in dst.iterdir())


def _select(w: Windows, index: torch.Tensor) -> Windows:
    return Windows(w.local_rotations[index], w.root_positions[index], w.positions[index], w.rotations[index],
                   w.contacts[index], w.offsets[index], w.stride)


def _global_frames(local_rotations: torch.Tensor, root_positions: torch.Tensor, offsets: torch.Tensor,
                   skeleton: Skeleton, chunk: int = 65536) -> tuple[torch.Tensor, torch.Tensor]:
    """Global quaternions (N, J, 4) and positions (N, J, 3) of N frames, in chunks."""
    rot, pos = [], []
    for i in range(0, len(root_positions), chunk):
        grot, gpos = forward_kinematics(quaternion_to_matrix(local_rotations[i:i + chunk]),
                                        root_positions[i:i + chunk], offsets[i:i + chunk], skeleton.parents)
        rot.append(matrix_to_quaternion(grot))
        pos.append(gpos)
    if not rot:
        return local_rotations.clone(), torch.zeros(*local_rotations.shape[:2], 3)
    return torch.cat(rot), torch.cat(pos)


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


class WindowSampler:
    """Random canonicalised training windows from a cache.

    Each batch draws one length uniformly in [min_frames, max_frames] and
    start frames uniformly among the windows of that length that fit inside
    a take; with ``mirror`` each window is mirrored with probability 0.5.
    A ``strided`` share of the batches holds coarse windows: a stride drawn
    uniformly in [1.5, max_stride], the length shortened where no take is
    long enough for it (long takes are few).
    """

    def __init__(self, cache: MotionCache, batch_size: int = 32, min_frames: int = MIN_FRAMES,
                 max_frames: int = MAX_FRAMES, mirror: bool = False, seed: int = 0, strided: float = 0.0,
                 max_stride: float = 9.0):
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
        self.strided, self.max_stride = strided, max_stride

    def sample(self) -> Windows:
        g = self.generator
        frames = int(torch.randint(self.min_frames, self.max_frames + 1, (1,), generator=g))
        stride = 1.0
        if self.strided > 0 and float(torch.rand(1, generator=g)) < self.strided:
            stride = 1.5 + float(torch.rand(1, generator=g)) * (self.max_stride - 1.5)
            while frames > self.min_frames and len(self.cache.window_starts(strided_span(frames, stride))) == 0:
                frames -= 1
            if len(self.cache.window_starts(strided_span(frames, stride))) == 0:
                stride = 1.0
        while len(self.cache.window_starts(strided_span(frames, stride))) == 0:
            frames -= 1
        valid = self.cache.window_starts(strided_span(frames, stride))
        starts = valid[torch.randint(len(valid), (self.batch_size,), generator=g)]
        mirror = torch.rand(self.batch_size, generator=g) < 0.5 if self.mirror else None
        return self.cache.windows(starts, frames, mirror, self.reflections, stride)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])


@torch.no_grad()
def neutral_pose(cache: MotionCache, windows: int = 4096, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """The data's average pose, facing +Z over the origin: a natural start for a new shot.

    The first frames of ``windows`` canonical windows (mirrored at random, so
    the pose is symmetric) are averaged joint by joint: quaternions on one
    hemisphere, summed and normalised (the chordal mean, fine for poses this
    close together), and the root height.

    Returns:
        local rotations (J, 4) and the root position (3,), float64.
    """
    sampler = WindowSampler(cache, batch_size=256, min_frames=2, max_frames=2, mirror=True, seed=seed)
    batches = [sampler.sample() for _ in range(max(1, windows // 256))]
    q = torch.cat([w.local_rotations[:, 0] for w in batches]).double()                 # (N, J, 4)
    q = torch.where((q * q[:1]).sum(-1, keepdim=True) < 0, -q, q)
    root = torch.cat([w.root_positions[:, 0] for w in batches]).double().mean(0)       # (3,)
    return quaternion_normalize(q.mean(0)), root * torch.tensor([0.0, 1.0, 0.0], dtype=root.dtype)
