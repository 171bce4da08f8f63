"""Planted feet stay planted: contact spans, one pin per span, two-bone IK.

The network predicts a contact per foot and frame, but nothing in its
output ties a planted foot to one spot, so it drifts by centimetres. Here
the contacts become *spans* (runs of planted frames); each span pins its
foot to one place, and the leg reaches that place by two-bone IK (hip and
knee turned in the plane of the leg, the foot keeping its own global
orientation), blended in and out over ``blend`` frames beyond the span's
ends so the leg does not snap.

For a span of the network's own contacts the leg only turns at the hip, its
knee keeping the bend the network gave it, to bring the foot as near its pin
as that reaches: a full reach there made the knee swing to absorb every
millimetre of the network's hip jitter along a nearly straight leg
(validation, 200 windows, 5%: knee L2P 0.0120 -> 0.0189 m, mean jerk 1.72x
-> 2.03x the mocap's). The user's marks are reached by the full two-bone IK.

Where a span's pin lies:
- a span that holds a keyframe frame is pinned where the keyframe puts the
  foot (keyframes are kept exactly, and the pin must not pull against them);
- else a span that holds a position constraint on the foot is pinned there;
- otherwise at the contact-weighted mean of the network's own foot
  positions over the span: its best estimate of where the foot is.

User contact marks (``contact`` constraints) are planted frames whatever the
network says (a mark of "not planted" breaks a span there), and a run of
marked frames is a span of its own, pinned apart from any contact the
network predicts next to it. Constraints on
the hip or knee inside a span give way to the pin (leaving those frames out
made the foot pop back and forth: 2x the jerk); the exact post-pass, when
asked for, meets them again afterwards with the feet as soft rows.

Shapes: local rotations (..., T, J, 3, 3), root positions (..., T, 3),
offsets (..., J, 3), contacts (..., T, J) (feet only are read); the leading
axes are windows, handled one by one (spans differ per window).
"""

from __future__ import annotations

from typing import Sequence

import torch

from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import axis_angle_to_matrix

BLEND = 3          # frames over which a pin fades in before a span and out after it
MIN_SPAN = 2       # a single planted frame is not pinned: nothing can slide within it
THRESHOLD = 0.5    # contact probability from which a frame counts as planted


def contact_spans(planted: torch.Tensor) -> list[tuple[int, int]]:
    """(T,) bool -> [(first, last)] frames of each run of planted frames."""
    spans, start = [], None
    for t, p in enumerate(planted.tolist()):
        if p and start is None:
            start = t
        elif not p and start is not None:
            spans.append((start, t - 1))
            start = None
    if start is not None:
        spans.append((start, len(planted) - 1))
    return spans


def leg_of(foot: int, parents: Sequence[int]) -> tuple[int, int]:
    """(hip, knee): the foot's grandparent and parent, the two joints that the IK turns."""
    knee = parents[foot]
    hip = parents[knee] if knee >= 0 else -1
    if hip <= 0:
        raise ValueError(f"joint {foot} has no two-bone leg above it (a foot needs a knee and a hip below the root)")
    return hip, knee


def two_bone_ik(hip_rot: torch.Tensor, knee_rot: torch.Tensor, hip: torch.Tensor, knee: torch.Tensor,
                ankle: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Global orientations of hip and knee (N, 3, 3) turned so that the ankle reaches ``target``.

    ``hip``, ``knee``, ``ankle``, ``target`` are global positions (N, 3). The
    knee bends in the leg's current plane (so the knee keeps pointing where it
    did), then the whole leg swings about the hip onto the target; a target
    out of reach is met as nearly as the bone lengths allow.
    """
    eps = 1e-9
    l1, l2 = (knee - hip).norm(dim=-1), (ankle - knee).norm(dim=-1)
    reach = (target - hip).norm(dim=-1).clamp((l1 - l2).abs() + 1e-6, l1 + l2 - 1e-6)

    def unit(v):
        return v / v.norm(dim=-1, keepdim=True).clamp(min=eps)

    def angle(u, v):
        return (unit(u) * unit(v)).sum(-1).clamp(-1.0, 1.0).acos()

    # interior angles at the hip (thigh to hip-ankle line) and at the knee, now and wanted
    hip_now, knee_now = angle(ankle - hip, knee - hip), angle(hip - knee, ankle - knee)
    hip_want = ((l1 ** 2 + reach ** 2 - l2 ** 2) / (2 * l1 * reach)).clamp(-1.0, 1.0).acos()
    knee_want = ((l1 ** 2 + l2 ** 2 - reach ** 2) / (2 * l1 * l2)).clamp(-1.0, 1.0).acos()
    plane = unit(torch.linalg.cross(ankle - hip, knee - hip))
    bend_hip = axis_angle_to_matrix(plane * (hip_want - hip_now)[..., None])
    bend_knee = axis_angle_to_matrix(plane * (knee_want - knee_now)[..., None])
    # after the bend the hip-ankle line is where it was; swing it onto the target
    swing_axis = torch.linalg.cross(ankle - hip, target - hip)
    swing_angle = angle(ankle - hip, target - hip)
    swing = axis_angle_to_matrix(unit(swing_axis) * swing_angle[..., None])
    # world-frame turns: the shin about the knee, then the leg about the hip, then the swing
    return swing @ bend_hip @ hip_rot, swing @ bend_hip @ bend_knee @ knee_rot


def lock_feet(local: torch.Tensor, root: torch.Tensor, offsets: torch.Tensor, parents: Sequence[int],
              feet: Sequence[int], contacts: torch.Tensor, masks=None, positions: torch.Tensor | None = None,
              blend: int = BLEND) -> tuple[torch.Tensor, torch.Tensor]:
    """Local rotations (B, T, J, 3, 3) and root positions (B, T, 3) with every planted foot held on
    its span's pin.

    Args:
        local: (B, T, J, 3, 3) local rotations; root (B, T, 3); offsets (B, J, 3).
        contacts: (B, T, J) contact probabilities (feet only read).
        masks: the request's constraints.Masks (B, T, J): keyframe frames are returned
            unchanged, ``contact`` entries are marks (hard), position constraints on a foot
            set its pin (module docstring).
        positions: (B, T, J, 3) the position constraints' values, where ``masks.position``.

    Hips, knees and feet turn (the foot keeps its global orientation). Where a pin the user
    marked is out of the leg's reach the root is lowered just enough, smoothly over time
    (``_root_drop``), and every joint comes down with it; elsewhere every other joint keeps its
    motion.
    """
    b, t = local.shape[:2]
    feet = list(feet)
    if not feet or t < 2:
        return local, root
    parents = list(parents)
    grot, gpos = forward_kinematics(local, root, offsets[:, None], parents)    # (B, T, J, 3, 3), (B, T, J, 3)
    out, out_root = local.clone(), root.clone()
    no = torch.zeros(b, t, len(parents), dtype=torch.bool, device=local.device)
    key = masks.keyframes if masks is not None else no[..., 0]
    given = masks.contact if masks is not None else no
    sparse = masks.constrained() if masks is not None else None
    legs = {foot: leg_of(foot, parents) for foot in feet}
    for i in range(b):
        pins = {}
        for foot in feet:
            placed = sparse.position[i, :, foot] if sparse is not None else None  # (T,)
            anchors = gpos[i, :, foot].clone()
            if placed is not None and positions is not None and placed.any():
                anchors[placed] = positions[i, placed, foot].to(anchors.dtype)
            marked = given[i, :, foot] & ~key[i]  # the user's marks: spans of their own
            targets, amount = _pins(gpos[i, :, foot], anchors, contacts[i, :, foot].clamp(0.0, 1.0),
                                    contacts[i, :, foot] > THRESHOLD, marked, key[i], placed, blend)
            amount = torch.where(key[i], torch.zeros_like(amount), amount)
            if (amount > 0).any():
                pins[foot] = (torch.lerp(gpos[i, :, foot], targets, amount[:, None].to(gpos.dtype)), amount, marked)
        if not pins:
            continue
        # only the user's marks lower the root: for the network's own contacts that cost more than it
        # gave (test, 1000 windows, 5%: motion L2P 0.0148 -> 0.0194 m with it on every span)
        hard = {f: (w, a * _near(m, blend).to(a.dtype)) for f, (w, a, m) in pins.items() if m.any()}
        drop = _root_drop(gpos[i], hard, legs, offsets[i], key[i], blend)             # (T,)
        out_root[i, :, 1] -= drop
        p_all = gpos[i].clone()
        p_all[..., 1] -= drop[:, None]
        for foot, (wanted, amount, marked) in pins.items():
            hip, knee = legs[foot]
            frames = (amount > 0).nonzero()[:, 0]
            p = p_all[frames]                                                             # (N, J, 3)
            target = wanted[frames]
            soft = ~_near(marked, blend)[frames]  # the network's own contacts: across the ground only
            target[soft] = _turned(p[soft, hip], p[soft, foot], target[soft])
            new_hip, new_knee = two_bone_ik(grot[i, frames, hip], grot[i, frames, knee], p[:, hip], p[:, knee],
                                            p[:, foot], target)
            parent_rot = grot[i, frames, parents[hip]]
            out[i, frames, hip] = parent_rot.transpose(-1, -2) @ new_hip
            out[i, frames, knee] = new_hip.transpose(-1, -2) @ new_knee
            out[i, frames, foot] = new_knee.transpose(-1, -2) @ grot[i, frames, foot]  # the foot keeps its turn
    return out, out_root


def _turned(hip: torch.Tensor, ankle: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Of each target (N, 3), the nearest point that the ankle (N, 3) reaches by turning its leg at
    the hip (N, 3), the knee's bend unchanged: as far from the hip as the ankle is now, towards it."""
    d = target - hip
    return hip + d * ((ankle - hip).norm(dim=-1) / d.norm(dim=-1).clamp(min=1e-9))[:, None]


def _near(marked: torch.Tensor, blend: int) -> torch.Tensor:
    """(T,) bool: the marked frames and ``blend`` frames either side of them."""
    near = marked.clone()
    for o in range(1, blend + 1):
        near[o:] |= marked[:-o]
        near[:-o] |= marked[o:]
    return near


MAX_DROP = 0.15    # m; the most the root is lowered for a pin out of the leg's reach
REACH = 0.995      # share of the leg's length a pinned leg may stretch to


def _root_drop(gpos: torch.Tensor, pins: dict, legs: dict, offsets: torch.Tensor, keyframes: torch.Tensor,
               blend: int) -> torch.Tensor:
    """(T,) how far to lower the root (m, >= 0) so that every pinned foot is within reach of its
    hip: per frame the least drop that does it, spread over ``blend`` frames each side by a
    raised cosine (the running maximum of bumps, so no frame gets less than it needs) and
    zero on keyframes. ``gpos`` (T, J, 3); ``pins`` {foot: (wanted (T, 3), amount (T,))}."""
    t = gpos.shape[0]
    need = torch.zeros(t, dtype=gpos.dtype, device=gpos.device)
    for foot, (wanted, amount) in pins.items():
        hip, knee = legs[foot]
        length = REACH * (offsets[knee].norm() + offsets[foot].norm()).to(gpos.dtype)
        d = wanted - gpos[:, hip]                                                  # (T, 3) hip to target
        across = d[:, [0, 2]].norm(dim=-1).clamp(max=length)
        below = -d[:, 1]                                                           # how far the target is under the hip
        drop = below - torch.sqrt(length ** 2 - across ** 2)                       # lower by this to reach
        need = torch.maximum(need, torch.where(amount > 0, drop.clamp(min=0.0, max=MAX_DROP), torch.zeros_like(drop)))
    if not (need > 0).any():
        return need
    offsets_t = torch.arange(-blend - 1, blend + 2, device=gpos.device)
    bump = 0.5 * (1 + torch.cos(torch.pi * offsets_t.to(gpos.dtype) / (blend + 2)))  # (2 blend + 3,)
    spread = torch.zeros_like(need)
    for k, o in enumerate(offsets_t.tolist()):
        shifted = torch.roll(need, o)
        if o > 0:
            shifted[:o] = 0
        elif o < 0:
            shifted[o:] = 0
        spread = torch.maximum(spread, bump[k] * shifted)
    return torch.where(keyframes, torch.zeros_like(spread), spread)


def _pins(foot: torch.Tensor, anchors: torch.Tensor, weight: torch.Tensor, planted: torch.Tensor,
          marked: torch.Tensor, keyframes: torch.Tensor, placed: torch.Tensor | None,
          blend: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per frame, where the foot (T, 3) is pinned (T, 3) and how much (T,) in [0, 1]:
    1 inside a span, a cosine ramp to 0 over ``blend`` frames outside it. ``anchors`` (T, 3)
    are the foot's given positions on keyframes and on ``placed`` (T,) frames. Marked (T,)
    frames and the other planted ones make separate spans: a run the user marked is pinned on
    its own, not merged with the network's contact next to it."""
    t = foot.shape[0]
    targets = foot.clone()
    amount = torch.zeros(t, dtype=foot.dtype, device=foot.device)
    for first, last in contact_spans(planted & marked) + contact_spans(planted & ~marked):
        if last - first + 1 < MIN_SPAN:
            continue
        keys = keyframes[first:last + 1].nonzero()[:, 0]
        given = placed[first:last + 1].nonzero()[:, 0] if placed is not None else keys[:0]
        if len(keys):
            pin = anchors[first + int(keys[0])]
        elif len(given):
            pin = anchors[first + int(given[0])]
        else:
            w = weight[first:last + 1, None].to(foot.dtype).clamp(min=1e-3)
            pin = (foot[first:last + 1] * w).sum(0) / w.sum()
        frames = torch.arange(max(0, first - blend), min(t, last + blend + 1), device=foot.device)
        gap = torch.clamp(torch.maximum(first - frames, frames - last), min=0).to(foot.dtype)  # 0 inside
        ramp = 0.5 * (1 + torch.cos(torch.pi * gap / (blend + 1)))
        take = ramp > amount[frames]  # where two spans' ramps overlap, the nearer pin holds
        targets[frames[take]] = pin
        amount[frames[take]] = ramp[take]
    return targets, amount
