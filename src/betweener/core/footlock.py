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
  one that holds two keyframes eases from the one's foot to the other's, or,
  where they lie more than ``SPLIT`` apart, steps between them where the
  network's own foot does (``_keyed_path``);
- else a span that holds a position constraint on the foot is pinned there;
- otherwise at the contact-weighted mean of the network's own foot
  positions over the span: its best estimate of where the foot is.

Between two spans nearer than their blends, the foot steps from the one's
pin to the other's over ``MIN_STEP`` frames or more, following the network's
own foot (``_step``): the pin nearer each frame held it, so the foot jumped
the pins' distance in one frame. With the two keyframes' step above, windows
whose largest foot step exceeds the mocap's by 10 cm or more went from 12 to
1 of 500 (validation, 5%; OOD 24 -> 14; ``benchmarks/foot_pops.py``).

User contact marks (``contact`` constraints) are planted frames whatever the
network says (a mark of "not planted" breaks a span there), and a run of
marked frames is a span of its own, pinned apart from any contact the
network predicts next to it. Constraints on
the hip or knee inside a span give way to the pin (leaving those frames out
made the foot pop back and forth: 2x the jerk); the exact post-pass, when
asked for, meets them again afterwards with the feet as soft rows.

Shapes: local rotations (..., T, J, 3, 3), root positions (..., T, 3),
offsets (..., J, 3), contacts (..., T, J) (feet only are read); the leading
axes are windows, handled one by one (spans differ per window). The work runs
in NumPy float64 (kinematics_np.py): on a window of tens of frames it is
several times cheaper than the same steps in torch, and it sits in every
drag step of the rig.
"""

from __future__ import annotations

import itertools
from typing import Sequence

import numpy as np
import torch

from betweener.core import kinematics_np as kn

BLEND = 3          # frames over which a pin fades in before a span and out after it
MIN_SPAN = 2       # a single planted frame is not pinned: nothing can slide within it
THRESHOLD = 0.5    # contact probability from which a frame counts as planted
# two keyframes in one span whose feet lie farther apart than SPLIT (m) are two plants with a step
# between them (within one true contact span of the validation split the feet of its first and last
# frames lay at most 7.9 cm apart, 2.9 cm at the 99th percentile: benchmarks/foot_pops.py)
SPLIT = 0.1
STEP = (0.2, 0.8)  # the shares of the way between their feet where the network's foot has left, has landed
MIN_STEP = 4       # frames: the least a step between two holds takes


def contact_spans(planted) -> list[tuple[int, int]]:
    """(T,) bool -> [(first, last)] frames of each run of planted frames."""
    edges = np.diff(np.concatenate([[0], np.asarray(planted, dtype=np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), (np.flatnonzero(edges == -1) - 1).tolist()))


def without_pinned(position: torch.Tensor, planted: torch.Tensor, feet: Sequence[int],
                   parents: Sequence[int]) -> torch.Tensor:
    """A position mask (..., T, J) bool without the entries that a pin holds: those of each foot on
    its planted (..., T, J) frames, and of the joints below it. The returned motion does not meet
    the network's reach there (inference.Inbetweener.run): it contradicts the network's own contact,
    and met, it made the feet slide (docs/model.md, "a planted foot keeps its pin")."""
    below = torch.from_numpy(kn.ancestry(tuple(parents)).copy())                   # (J, J): [j, a] a is j or above
    out = position.clone()
    for foot in feet:
        out &= ~(planted[..., foot, None] & below[:, foot])
    return out


def leg_of(foot: int, parents: Sequence[int]) -> tuple[int, int]:
    """(hip, knee): the foot's grandparent and parent, the two joints that the IK turns."""
    knee = parents[foot]
    hip = parents[knee] if knee >= 0 else -1
    if hip <= 0:
        raise ValueError(f"joint {foot} has no two-bone leg above it (a foot needs a knee and a hip below the root)")
    return hip, knee


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(kn.norm(v), 1e-9)[..., None]


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(kn.dot(_unit(u), _unit(v)), -1.0, 1.0))


def two_bone_ik(hip_rot: np.ndarray, knee_rot: np.ndarray, hip: np.ndarray, knee: np.ndarray,
                ankle: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global orientations of hip and knee (N, 3, 3) turned so that the ankle reaches ``target``.

    ``hip``, ``knee``, ``ankle``, ``target`` are global positions (N, 3), float64. The
    knee bends in the leg's current plane (so the knee keeps pointing where it
    did), then the whole leg swings about the hip onto the target; a target
    out of reach is met as nearly as the bone lengths allow.
    """
    l1, l2 = kn.norm(knee - hip), kn.norm(ankle - knee)
    reach = np.clip(kn.norm(target - hip), np.abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6)
    # interior angles at the hip (thigh to hip-ankle line) and at the knee, now and wanted
    hip_now, knee_now = _angle(ankle - hip, knee - hip), _angle(hip - knee, ankle - knee)
    hip_want = np.arccos(np.clip((l1 ** 2 + reach ** 2 - l2 ** 2) / (2 * l1 * reach), -1.0, 1.0))
    knee_want = np.arccos(np.clip((l1 ** 2 + l2 ** 2 - reach ** 2) / (2 * l1 * l2), -1.0, 1.0))
    plane = _unit(np.cross(ankle - hip, knee - hip))
    bend_hip = kn.axis_angle_to_matrix(plane * (hip_want - hip_now)[..., None])
    bend_knee = kn.axis_angle_to_matrix(plane * (knee_want - knee_now)[..., None])
    # after the bend the hip-ankle line is where it was; swing it onto the target
    swing_axis = np.cross(ankle - hip, target - hip)
    swing = kn.axis_angle_to_matrix(_unit(swing_axis) * _angle(ankle - hip, target - hip)[..., None])
    # world-frame turns: the shin about the knee, then the leg about the hip, then the swing
    leg = swing @ bend_hip
    return leg @ hip_rot, leg @ bend_knee @ knee_rot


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
    motion. Torch tensors in and out, of the input's dtype; entries left alone keep their bits
    in float64.
    """
    b, t = local.shape[:2]
    if not list(feet) or t < 2:
        return local, root
    out, out_root = _lock_feet(
        local.detach().cpu().double().numpy(), root.detach().cpu().double().numpy(),
        offsets.detach().cpu().double().numpy(), tuple(parents), list(feet), contacts.detach().cpu().double().numpy(),
        _mask_arrays(masks), None if positions is None else positions.detach().cpu().double().numpy(), blend)
    return (torch.from_numpy(out).to(local.dtype).to(local.device),
            torch.from_numpy(out_root).to(root.dtype).to(root.device))


def lock_feet_quaternions(local_q: torch.Tensor, root: torch.Tensor, offsets, parents: Sequence[int],
                          feet: Sequence[int], contacts: torch.Tensor, masks, positions: torch.Tensor | None
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """``lock_feet`` on one motion given as local quaternions (T, J, 4) float64, root (T, 3), offsets
    (J, 3), contacts (T, J), masks (1, T, J), positions (1, T, J, 3): the quaternions it leaves
    alone are returned bit for bit, the others on the side of the ones they replace."""
    if not list(feet) or local_q.shape[0] < 2:
        return local_q, root
    q = local_q.numpy()
    before = kn.quaternion_to_matrix(q)
    locked, lowered = _lock_feet(
        before[None], root.numpy()[None], np.asarray(offsets, dtype=np.float64)[None], tuple(parents), list(feet),
        contacts.double().numpy()[None], _mask_arrays(masks),
        None if positions is None else positions.double().numpy(), BLEND)
    changed = (locked[0] != before).reshape(before.shape[:-2] + (9,)).any(-1)          # (T, J)
    new = kn.matrix_to_quaternion(locked[0][changed])
    out = q.copy()
    out[changed] = new * np.sign(kn.dot(new, q[changed]) + 1e-30)[:, None]
    return torch.from_numpy(out), torch.from_numpy(lowered[0])


def _mask_arrays(masks) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """What _lock_feet reads of a request's Masks (or None): keyframes (B, T), contact marks
    (B, T, J) and the sparse position constraints (B, T, J), as NumPy arrays."""
    if masks is None:
        return None
    return masks.keyframes.cpu().numpy(), masks.contact.cpu().numpy(), masks.constrained().position.cpu().numpy()


def _lock_feet(local: np.ndarray, root: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...], feet: list[int],
               contacts: np.ndarray, masks, positions: np.ndarray | None, blend: int) -> tuple[np.ndarray, np.ndarray]:
    """lock_feet on float64 arrays; ``masks`` is (keyframes (B, T), contact marks (B, T, J),
    sparse position constraints (B, T, J)) or None."""
    b, t = local.shape[:2]
    out, out_root = local.copy(), root.copy()
    if masks is None:
        key, given, placed_all = np.zeros((b, t), bool), np.zeros((b, t, len(parents)), bool), None
    else:
        key, given, placed_all = masks
    legs = {foot: leg_of(foot, parents) for foot in feet}
    for i in range(b):
        grot, gpos = kn.forward_kinematics(local[i], root[i], offsets[i], parents)     # (T, J, 3, 3), (T, J, 3)
        pins = {}
        for foot in feet:
            placed = placed_all[i, :, foot] if placed_all is not None else None           # (T,)
            anchors = gpos[:, foot].copy()
            if placed is not None and positions is not None and placed.any():
                anchors[placed] = positions[i, placed, foot]
            marked = given[i, :, foot] & ~key[i]  # the user's marks: spans of their own
            targets, amount = _pins(gpos[:, foot], anchors, np.clip(contacts[i, :, foot], 0.0, 1.0),
                                    contacts[i, :, foot] > THRESHOLD, marked, key[i], placed, blend)
            amount[key[i]] = 0.0
            if (amount > 0).any():
                pins[foot] = (gpos[:, foot] + amount[:, None] * (targets - gpos[:, foot]), amount, marked)
        if not pins:
            continue
        # only the user's marks lower the root: for the network's own contacts that cost more than it
        # gave (test, 1000 windows, 5%: motion L2P 0.0148 -> 0.0194 m with it on every span)
        hard = {f: (w, a * _near(m, blend)) for f, (w, a, m) in pins.items() if m.any()}
        drop = _root_drop(gpos, hard, legs, offsets[i], key[i], blend)                  # (T,)
        out_root[i, :, 1] -= drop
        p_all = gpos.copy()
        p_all[..., 1] -= drop[:, None]
        # every foot's frames in one IK call: its many small NumPy calls cost as much for 2 frames as for 30
        chains, parts = [], []
        for foot, (wanted, amount, marked) in pins.items():
            hip, knee = legs[foot]
            frames = np.flatnonzero(amount > 0)
            p = p_all[frames]                                                             # (N, J, 3)
            target = wanted[frames]
            soft = ~_near(marked, blend)[frames]  # the network's own contacts: across the ground only
            target[soft] = _turned(p[soft, hip], p[soft, foot], target[soft])
            chains.append((foot, hip, knee, frames))
            parts.append((grot[frames, hip], grot[frames, knee], p[:, hip], p[:, knee], p[:, foot], target))
        new_hips, new_knees = two_bone_ik(*(np.concatenate(x) for x in zip(*parts)))  # (sum N, 3, 3) each
        start = 0
        for foot, hip, knee, frames in chains:
            new_hip, new_knee = new_hips[start:start + len(frames)], new_knees[start:start + len(frames)]
            start += len(frames)
            out[i, frames, hip] = kn.transpose(grot[frames, parents[hip]]) @ new_hip
            out[i, frames, knee] = kn.transpose(new_hip) @ new_knee
            out[i, frames, foot] = kn.transpose(new_knee) @ grot[frames, foot]  # the foot keeps its turn
    return out, out_root


def _turned(hip: np.ndarray, ankle: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Of each target (N, 3), the nearest point that the ankle (N, 3) reaches by turning its leg at
    the hip (N, 3), the knee's bend unchanged: as far from the hip as the ankle is now, towards it."""
    d = target - hip
    return hip + d * (kn.norm(ankle - hip) / np.maximum(kn.norm(d), 1e-9))[:, None]


def _near(marked: np.ndarray, blend: int) -> np.ndarray:
    """(T,) bool: the marked frames and ``blend`` frames either side of them."""
    near = marked.copy()
    for o in range(1, blend + 1):
        near[o:] |= marked[:-o]
        near[:-o] |= marked[o:]
    return near


MAX_DROP = 0.15    # m; the most the root is lowered for a pin out of the leg's reach
REACH = 0.995      # share of the leg's length a pinned leg may stretch to


def _root_drop(gpos: np.ndarray, pins: dict, legs: dict, offsets: np.ndarray, keyframes: np.ndarray,
               blend: int) -> np.ndarray:
    """(T,) how far to lower the root (m, >= 0) so that every pinned foot is within reach of its
    hip: per frame the least drop that does it, spread over ``blend`` frames each side by a
    raised cosine (the running maximum of bumps, so no frame gets less than it needs) and
    zero on keyframes. ``gpos`` (T, J, 3); ``pins`` {foot: (wanted (T, 3), amount (T,))}."""
    t = gpos.shape[0]
    need = np.zeros(t)
    for foot, (wanted, amount) in pins.items():
        hip, knee = legs[foot]
        length = REACH * (kn.norm(offsets[knee]) + kn.norm(offsets[foot]))
        d = wanted - gpos[:, hip]                                                  # (T, 3) hip to target
        across = np.minimum(kn.norm(d[:, [0, 2]]), length)
        below = -d[:, 1]                                                           # how far the target is under the hip
        drop = below - np.sqrt(length ** 2 - across ** 2)                          # lower by this to reach
        need = np.maximum(need, np.where(amount > 0, np.clip(drop, 0.0, MAX_DROP), 0.0))
    if not (need > 0).any():
        return need
    spread = np.zeros(t)
    for o in range(-blend - 1, blend + 2):
        bump = 0.5 * (1 + np.cos(np.pi * o / (blend + 2)))
        shifted = np.zeros(t)
        if o >= 0:
            shifted[o:] = need[:t - o]
        else:
            shifted[:o] = need[-o:]
        spread = np.maximum(spread, bump * shifted)
    return np.where(keyframes, 0.0, spread)


def least_jerk_ease(s: np.ndarray) -> np.ndarray:
    """(...,) shares s in [0, 1] -> 10 s^3 - 15 s^4 + 6 s^5: the least-jerk way from 0 to 1, at rest at both ends."""
    return s ** 3 * (10 - 15 * s + 6 * s ** 2)


def _step_frames(foot: np.ndarray, a: int, b: int, pa: np.ndarray, pb: np.ndarray) -> tuple[int, int]:
    """Where a foot held at ``pa`` on frame a and at ``pb`` on frame b leaves the one and lands on the
    other (a <= left < landed <= b): by how far along pa -> pb the network's own foot (T, 3) is
    (below STEP[0] still on pa, above STEP[1] already on pb), at least MIN_STEP frames apart."""
    d = pb - pa
    s = (foot[a:b + 1] - pa) @ d / max(float(d @ d), 1e-12)                       # (b - a + 1,)
    left, landed = a, b
    while left + 1 < b and s[left + 1 - a] < STEP[0]:
        left += 1
    while landed - 1 > a and s[landed - 1 - a] > STEP[1]:
        landed -= 1
    if landed - left < MIN_STEP:  # the network's foot jumps, or goes back: a step of MIN_STEP frames about it
        middle = (left + landed) // 2
        left = max(a, min(middle - MIN_STEP // 2, b - MIN_STEP))
        landed = min(b, left + MIN_STEP)
    return left, landed


def _keyed_path(foot: np.ndarray, anchors: np.ndarray, keys: np.ndarray, first: int, last: int) -> np.ndarray:
    """(last - first + 1, 3): where a span holding the keyframes ``keys`` (ascending frames) pins its
    foot (T, 3), frame by frame. Before the first keyframe and after the last the pin is that
    keyframe's foot (``anchors`` (T, 3)). Between two keyframes whose feet lie within SPLIT the pin
    eases from one to the other (least jerk). Farther apart, the foot must have stepped between
    them, whatever the contacts say: it holds on the first up to where the network's own foot
    leaves, steps along the network's foot (``_along``), and holds on the second from where the
    network's foot lands (``_step_frames``).
    Pinned to the first keyframe's foot throughout, it jumped to the last keyframe's on its frame."""
    path = np.repeat(anchors[keys[0]][None], last - first + 1, axis=0)
    path[keys[-1] - first:] = anchors[keys[-1]]
    for a, b in zip(keys[:-1].tolist(), keys[1:].tolist()):
        pa, pb = anchors[a], anchors[b]
        if kn.norm(pb - pa) <= SPLIT:
            u = least_jerk_ease((np.arange(a, b + 1) - a) / max(b - a, 1))[:, None]
            path[a - first:b - first + 1] = pa + u * (pb - pa)
            continue
        left, landed = _step_frames(foot, a, b, pa, pb)
        path[a - first:left - first] = pa
        path[landed + 1 - first:b - first + 1] = pb
        path[left - first:landed - first + 1] = _along(foot, left, landed, pa, pb)
    return path


def _along(foot: np.ndarray, left: int, landed: int, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """(landed - left + 1, 3): a step from ``p0`` on frame ``left`` to ``p1`` on frame ``landed`` along
    the network's own foot (T, 3), shifted by an offset that eases (least jerk) from the one pin's to
    the other's: it leaves and lands where the network's foot does."""
    frames = np.arange(left, landed + 1)
    u = least_jerk_ease((frames - left) / max(landed - left, 1))[:, None]
    return foot[frames] + (1 - u) * (p0 - foot[left]) + u * (p1 - foot[landed])


def _holds(foot: np.ndarray, anchors: np.ndarray, weight: np.ndarray, planted: np.ndarray, marked: np.ndarray,
           keyframes: np.ndarray, placed: np.ndarray | None) -> list[tuple[int, int, np.ndarray, bool]]:
    """[(first, last, path (last - first + 1, 3), marked)] in frame order: the runs of frames on
    which a foot (T, 3) is held, where, frame by frame (module docstring), and whether the user
    marked them."""
    holds = []
    for spans, mark in ((contact_spans(planted & marked), True), (contact_spans(planted & ~marked), False)):
        for first, last in spans:
            if last - first + 1 < MIN_SPAN:
                continue
            keys = first + np.flatnonzero(keyframes[first:last + 1])
            given = first + np.flatnonzero(placed[first:last + 1]) if placed is not None else keys[:0]
            if len(keys):
                path = _keyed_path(foot, anchors, keys, first, last)
            else:
                if len(given):
                    pin = anchors[given[0]]
                else:
                    w = np.maximum(weight[first:last + 1, None], 1e-3)
                    pin = (foot[first:last + 1] * w).sum(0) / w.sum()
                path = np.repeat(pin[None], last - first + 1, axis=0)
            holds.append((first, last, path, mark))
    return sorted(holds, key=lambda h: h[0])


def _pins(foot: np.ndarray, anchors: np.ndarray, weight: np.ndarray, planted: np.ndarray,
          marked: np.ndarray, keyframes: np.ndarray, placed: np.ndarray | None,
          blend: int) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, where the foot (T, 3) is pinned (T, 3) and how much (T,) in [0, 1]:
    1 on a hold (``_holds``), a cosine ramp to 0 over ``blend`` frames outside it. ``anchors``
    (T, 3) are the foot's given positions on keyframes and on ``placed`` (T,) frames. Marked (T,)
    frames and the other planted ones make separate spans: a run the user marked is pinned on
    its own, not merged with the network's contact next to it. Between two holds nearer than
    their ramps reach, the foot steps from the one to the other (``_step``)."""
    t = foot.shape[0]
    targets = foot.copy()
    amount = np.zeros(t)
    holds = _holds(foot, anchors, weight, planted, marked, keyframes, placed)
    for first, last, path, _ in holds:
        frames = np.arange(max(0, first - blend), min(t, last + blend + 1))
        gap = np.maximum(np.maximum(first - frames, frames - last), 0)  # 0 inside
        ramp = 0.5 * (1 + np.cos(np.pi * gap / (blend + 1)))
        take = ramp > amount[frames]
        targets[frames[take]] = path[np.clip(frames[take] - first, 0, last - first)]
        amount[frames[take]] = ramp[take]
    for before, after in itertools.pairwise(holds):
        if after[0] - before[1] <= 2 * blend + 1:  # their ramps overlap: where they met, the pin jumped
            _step(foot, targets, amount, before, after)
    return targets, amount


def _step(foot: np.ndarray, targets: np.ndarray, amount: np.ndarray, before: tuple, after: tuple) -> None:
    """The foot (T, 3) steps from the hold ``before`` to ``after`` (``_holds``' tuples) along the
    network's own foot (``_along``), MIN_STEP frames or more, taken from the ends of holds the user
    did not mark. ``targets`` (T, 3) and ``amount`` (T,) change in place."""
    (first, left, path0, m0), (landed, last, path1, m1) = before, after
    while landed - left < MIN_STEP:
        moved = False
        if not m0 and left > first:
            left, moved = left - 1, True
        if landed - left < MIN_STEP and not m1 and landed < last:
            landed, moved = landed + 1, True
        if not moved:
            break
    targets[left:landed + 1] = _along(foot, left, landed, path0[left - first], path1[landed - after[0]])
    amount[left:landed + 1] = 1.0
