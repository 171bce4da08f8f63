"""Long shots, coarse to fine: a gap of any length between two keyframes.

The network sees windows of at most ``MAX_FRAMES`` (30) frames; its
receptive field ends there (the paper's section 6). A longer window is made
in two passes of the same network:

1. **Coarse.** The window sampled at ``n`` = MAX_FRAMES samples, s = (T-1) /
   (n-1) frames apart (sample i at frame round(i s)), run with its stride
   as an input (the model is trained on such windows, data.WindowSampler):
   the plan of where the body goes. It sees the keyframes (each interior one
   at its nearest sample) and the root's position constraints, which move
   the whole body, and the constraints of the root and the legs (``plan``)
   that fall on a sample's own frame: where the body stands and steps.
   Every other constraint acts in the fine pass alone, at its own frame (on
   the coarse samples it would land up to s/2 frames off, and the fine pass
   would then meet it twice, frames apart). Validation, 30 windows of 61-120
   frames, 5%, with the exact post-pass: motion L2P 0.0245 -> 0.0224 m, mean
   jerk 2.19x -> 1.88x the truth's, foot skating 3.33x -> 3.11x (the arms
   too: 0.0219 m, 1.83x; the arms add little to the plan, and kept out of it
   an edit of a hand stays in its segment).
2. **Fine.** The window is cut at some coarse samples (and at every interior
   keyframe) into segments of at most MAX_FRAMES frames; each segment is a
   window of its own between two full poses (the coarse pass's, or the
   keyframes), with the request's constraints inside it. Where the samples
   are more than 2 frames apart (a window of 60 frames or more), the
   segments are of up to 2 MAX_FRAMES - 1 frames, and each is made coarse to
   fine again, so a 240-frame window goes from samples 8 frames apart to 2
   to 1; a segment that a cut at the nearest sample left a few frames over
   MAX_FRAMES is made so too. Validation, 30 windows of 121-240 frames, 5%,
   with the exact post-pass: motion L2P 0.0212 -> 0.0193 m, mean jerk 2.57x
   -> 2.12x the truth's, foot skating 3.69x -> 3.13x (with segments of up to
   45 frames: 0.0201 m, 2.26x, 3.18x); 61-120 frames: 0.0224 -> 0.0221 m,
   1.88x -> 1.87x, 3.11x -> 2.92x; 31-60: 0.0205 -> 0.0204 m, 1.24x ->
   1.21x, 2.27x -> 2.01x. (Holding the root
   also at the coarse samples between, every s frames, made the motion
   follow the coarse pass's own error: on 20 validation windows of 61-120
   frames, L2P 0.72x against 0.64x interpolation's, jerk 4.8x against 3.4x
   the truth's.)
3. **Joins.** Two segments meet at a coarse pose with velocities that
   need not agree; over ``JOIN`` frames each side of such a join the motion
   is blended towards its own smoothed self (a raised cosine, 1 at the
   join), so the velocity turns there without a kink. Keyframes are never
   joins and stay exact.

Everything is a :class:`~betweener.request.RequestArrays`, so each pass
is a request the rig already knows how to run (``run_window``). An edit of
a hand, or of a foot between the coarse samples, changes one segment's
request only; the rig keeps the other passes' results
(inference.Inbetweener's window cache), so a long shot edited in one place
regenerates that segment alone. An edit of the legs on a sample's frame
changes the plan, and the whole window is made again.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable, Sequence

import numpy as np
import torch

from betweener.core.kinematics_np import ancestry
from betweener.data.windows import MAX_FRAMES, sample_frames
from betweener.models.masks import Masks
from betweener.rig.request import RequestArrays

JOIN = 4  # frames on each side of a join between fine segments that are blended

# (request, masks, stride) -> local rotations (T, J, 4), root (T, 3), contacts (T, J), world frame
WindowRunner = Callable[[RequestArrays, Masks, float], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
# (request, masks) -> the same, for a window longer than MAX_FRAMES
LongRunner = Callable[[RequestArrays, Masks], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


def is_long(frames: int) -> bool:
    return frames > MAX_FRAMES


def coarse_grid(frames: int, samples: int = MAX_FRAMES) -> tuple[torch.Tensor, float]:
    """(n,) the frames of the coarse samples of a window of ``frames`` frames, and their stride."""
    stride = (frames - 1) / (samples - 1)
    grid = sample_frames(samples, stride)
    grid[-1] = frames - 1
    return grid, stride


def fine_keys(frames: int, grid: torch.Tensor, keyframes: list[int], longest: int = MAX_FRAMES) -> list[int]:
    """The frames where the window is cut for the fine pass: both ends, every keyframe, and coarse
    samples as evenly spread as segments of at most ``longest`` frames allow."""
    bounds = sorted(set(keyframes) | {0, frames - 1})
    keys: list[int] = []
    samples = grid.tolist()
    for a, b in zip(bounds[:-1], bounds[1:]):
        keys.append(a)
        pieces = math.ceil((b - a) / (longest - 1))
        if pieces > 1:
            inside = [g for g in samples if a < g < b]
            for k in range(1, pieces):
                wanted = a + k * (b - a) / pieces
                keys.append(min(inside, key=lambda g: abs(g - wanted)) if inside else round(wanted))
    keys.append(frames - 1)
    return sorted(set(keys))


def plan_joints(parents: Sequence[int], feet: Sequence[int]) -> list[int]:
    """The joints whose constraints steer the coarse pass (module docstring): the root, and each
    foot with the joints above it and below it."""
    anc = ancestry(tuple(int(p) for p in parents))                              # (J, J): [j, a] a is j or above j
    feet = list(feet)
    legs = anc[feet].any(0) | anc[:, feet].any(1)                               # above a foot, or below one
    legs[0] = True
    return np.flatnonzero(legs).tolist()


def coarse_request(r: RequestArrays, grid: torch.Tensor, plan: Sequence[int] = ()) -> RequestArrays:
    """The request on the coarse samples: each interior keyframe and root position constraint at its
    nearest sample, and the constraints of the ``plan`` joints on the samples' own frames."""
    n, t = len(grid), r.frames
    stride = (t - 1) / (n - 1)
    nearest = torch.round(torch.arange(t, dtype=torch.float64) / stride).long().clamp(0, n - 1)  # (T,)
    m = r.masks
    sample_of_key = {f: int(nearest[f]) for f in r.keyframe_frames}
    sample_of_key[0], sample_of_key[t - 1] = 0, n - 1
    keys = sorted(set(sample_of_key.values()))
    key_rot = torch.stack([r.keyframe_rotations[[sample_of_key[f] for f in r.keyframe_frames].index(i)] for i in keys])
    key_root = torch.stack([r.keyframe_roots[[sample_of_key[f] for f in r.keyframe_frames].index(i)] for i in keys])
    key = torch.zeros(1, n, dtype=torch.bool)
    key[0, keys] = True

    def gather(mask: torch.Tensor, values: torch.Tensor | None):
        """(1, T, J) mask and (1, T, J, ...) values -> the same on the n samples (interior frames only)."""
        out_mask = torch.zeros(1, n, mask.shape[2], dtype=torch.bool)
        out_values = None if values is None else values.new_zeros((1, n) + values.shape[2:])
        sparse = mask & ~m.keyframes[..., None] & ~key[:, nearest, None]
        frames, joints = torch.nonzero(sparse[0], as_tuple=True)
        out_mask[0, nearest[frames], joints] = True
        if values is not None:
            out_values[0, nearest[frames], joints] = values[0, frames, joints]
        return out_mask, out_values

    root_only = torch.zeros_like(m.position)
    root_only[..., 0] = True
    on_grid = torch.zeros_like(m.position)
    on_grid[0, grid[:, None], torch.tensor(list(plan), dtype=torch.long)[None]] = True
    pos_mask, positions = gather(m.position & (root_only | on_grid), r.positions)
    rot_mask, rotations = gather(m.rotation & on_grid, r.rotations)
    con_mask, contacts = gather(torch.zeros_like(m.contact), r.contacts)
    given = torch.zeros_like(con_mask)
    radius = torch.full((1, n, m.position.shape[2], 3), math.inf, dtype=r.radius.dtype)
    falloff = torch.zeros_like(radius, dtype=r.falloff.dtype)
    rotations = torch.where(rot_mask[..., None, None], rotations, torch.eye(3, dtype=rotations.dtype))
    full = key[..., None].expand_as(pos_mask)
    masks = Masks(key, pos_mask | full, rot_mask | full, con_mask | full)
    return replace(r, frames=n, keyframe_frames=keys, keyframe_rotations=key_rot, keyframe_roots=key_root,
                   masks=masks, positions=positions, rotations=rotations, contacts=contacts, given_contacts=given,
                   radius=radius, falloff=falloff)


def segment_request(r: RequestArrays, masks: Masks, a: int, b: int, key_rot: torch.Tensor,
                    key_root: torch.Tensor) -> tuple[RequestArrays, Masks]:
    """Frames a..b of ``r`` (under ``masks``) as a window between two full poses ``key_rot`` (2, J, 4) /
    ``key_root`` (2, 3)."""
    sl = slice(a, b + 1)
    t = b - a + 1
    key = torch.zeros(1, t, dtype=torch.bool)
    key[0, [0, t - 1]] = True
    full = key[..., None].expand(1, t, masks.position.shape[2])
    position = (masks.position[:, sl] & ~masks.keyframes[:, sl, None]) | full
    positions = r.positions[:, sl]
    seg_masks = Masks(key, position, (masks.rotation[:, sl] & ~masks.keyframes[:, sl, None]) | full,
                      (masks.contact[:, sl] & ~masks.keyframes[:, sl, None]) | full)
    seg = replace(r, frames=t, keyframe_frames=[0, t - 1], keyframe_rotations=key_rot, keyframe_roots=key_root,
                  masks=seg_masks, positions=positions, rotations=r.rotations[:, sl], contacts=r.contacts[:, sl],
                  given_contacts=r.given_contacts[:, sl], radius=r.radius[:, sl], falloff=r.falloff[:, sl])
    return seg, seg_masks


def generate_long(run_window: WindowRunner, r: RequestArrays, masks: Masks, plan: Sequence[int] = (),
                  run_long: LongRunner | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The motion of a window longer than MAX_FRAMES, coarse to fine (module docstring), ``plan``
    the joints (plan_joints) whose constraints on the coarse samples' frames steer the coarse pass;
    same returns as ``run_window``: local rotations (T, J, 4), root (T, 3), contacts (T, J).
    ``run_long`` makes a segment longer than MAX_FRAMES (default: generate_long itself), so that a
    cache of whole segments can answer those an edit did not touch."""
    t = r.frames
    grid, stride = coarse_grid(t)
    coarse = coarse_request(replace(r, masks=masks), grid, plan)
    c_rot, c_root, _ = run_window(coarse, coarse.masks, stride)                         # (n, J, 4), (n, 3)
    # a plan of samples more than 2 frames apart is refined by another level before the frames
    keys = fine_keys(t, grid, r.keyframe_frames, 2 * MAX_FRAMES - 1 if stride > 2 else MAX_FRAMES)
    pose_rot, pose_root = {}, {}
    for i, g in enumerate(grid.tolist()):
        pose_rot[g], pose_root[g] = c_rot[i], c_root[i]
    for k, f in enumerate(r.keyframe_frames):
        pose_rot[f], pose_root[f] = r.keyframe_rotations[k], r.keyframe_roots[k]
    j = r.keyframe_rotations.shape[1]
    local = torch.zeros(t, j, 4, dtype=torch.float64)
    root = torch.zeros(t, 3, dtype=torch.float64)
    contacts = torch.zeros(t, j, dtype=torch.float64)
    for a, b in zip(keys[:-1], keys[1:]):
        seg, seg_masks = segment_request(r, masks, a, b, torch.stack([pose_rot[a], pose_rot[b]]),
                                         torch.stack([pose_root[a], pose_root[b]]))
        if not is_long(seg.frames):
            q, p, c = run_window(seg, seg_masks, 1.0)
        elif run_long is not None:
            q, p, c = run_long(seg, seg_masks)
        else:
            q, p, c = generate_long(run_window, seg, seg_masks, plan)
        local[a:b + 1], root[a:b + 1], contacts[a:b + 1] = q, p, c
    joins = [k for k in keys[1:-1] if k not in r.keyframe_frames]
    return (*smooth_joins(local, root, joins, r.keyframe_frames), contacts)


def smooth_joins(local: torch.Tensor, root: torch.Tensor, joins: list[int], keyframes: list[int],
                 width: int = JOIN) -> tuple[torch.Tensor, torch.Tensor]:
    """Local rotations (T, J, 4) and root (T, 3) blended towards their smoothed selves around each
    join frame (module docstring); keyframe frames kept."""
    t = local.shape[0]
    if not joins:
        return local, root
    frames = torch.arange(t, dtype=torch.float64)
    gap = (frames[:, None] - torch.tensor(joins, dtype=torch.float64)[None]).abs().amin(1)   # (T,)
    weight = torch.where(gap <= width, 0.5 * (1 + torch.cos(torch.pi * gap / (width + 1))), torch.zeros_like(gap))
    weight[keyframes] = 0.0
    q = local.clone()
    flip = ((q[1:] * q[:-1]).sum(-1) < 0).to(torch.float64)                                   # (T-1, J)
    sign = 1 - 2 * (torch.cumsum(flip, 0) % 2)                                                 # a continuous path
    q[1:] = q[1:] * sign[..., None]
    kernel = torch.exp(-0.5 * (torch.arange(-width, width + 1, dtype=torch.float64) / (width / 2)) ** 2)
    kernel = kernel / kernel.sum()

    def smoothed(x):  # (T, C): Gaussian over frames, the ends held
        padded = torch.cat([x[:1].expand(width, -1), x, x[-1:].expand(width, -1)])
        return torch.nn.functional.conv1d(padded.T[:, None], kernel[None, None])[:, 0].T

    sq = smoothed(q.reshape(t, -1)).reshape(q.shape)
    sq = sq / sq.norm(dim=-1, keepdim=True)
    w = weight[:, None, None]
    out_q = (1 - w) * q + w * sq
    out_q = torch.where(w > 0, out_q / out_q.norm(dim=-1, keepdim=True), local)  # elsewhere bit for bit
    out_root = torch.lerp(root, smoothed(root), weight[:, None])
    out_root[keyframes] = root[keyframes]
    return out_q, out_root
