"""A prepared cache in memory, and random training windows from it.

A cache (``betweener.cache/1``, written by prepare.py) is one folder:
``index.json`` (skeleton, fps, takes and splits) and one NPZ per split with
every take's local rotations, root positions and foot contacts end to end.
:class:`MotionCache` holds a split as tensors, with global positions and
orientations computed once; :class:`WindowSampler` draws canonical windows
from it (windows.py). :func:`pack_cache` writes a compact copy for a GPU
machine (smallest-three quaternions in 16 bits).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import matrix_to_quaternion, quaternion_normalize, quaternion_to_matrix
from betweener.core.skeleton import Skeleton
from betweener.data.windows import (
    MAX_FRAMES,
    MIN_FRAMES,
    Windows,
    _select,
    canonicalize,
    mirror_reflections,
    mirror_windows,
    sample_frames,
    strided_span,
)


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
