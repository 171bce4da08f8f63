"""Retargeting between the model's skeleton and a character's, both ways.

Shapes: rotations are matrices (..., J, 3, 3) acting on column vectors, positions (..., 3) or
(..., J, 3), Y up, meters (``rotations.py``); M joints on the model's side, C on the
character's. ``pairs`` are the mapped (model joint, character joint) pairs; every other
character joint follows its parent with its rest local rotation, every other model joint
its parent with its reference local rotation.

The two skeletons are tied by one *reference pose* of the model matching the character's
rest pose (:func:`reference_pose`): the model's neutral pose (the training data's average,
facing +Z), turned to face where the character's rest pose faces, then each mapped joint
turned so that its bones point where the character's do (the smallest such turn: one bone
below the joint, or a best fit over several, as the hips' three). A mapped character
joint's global rotation is then the model joint's global rotation times the rest-pose
difference ``D = R_ref^T G_rest`` (:func:`rest_differences`): in the reference pose the
character stands in its rest pose, whatever that is (T-pose, A-pose, rolled bones), and
every bone turns with its model joint from there. The root is placed by the hips: the
character's hips at ``scale`` times the model's (``scale``: the ratio of hip heights above
the feet in the two poses), with the bones from the character's root down to its hips
(a root bone on the floor) held at their rest rotations.

Model -> character -> model gives back every mapped joint's global rotation and the hips'
position to rounding, so joint positions too where every model joint is mapped.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from betweener.core.kinematics import forward_kinematics, global_positions, global_to_local, local_to_global
from betweener.core.rotations import axis_angle_to_matrix
from betweener.core.skeleton import children_of

_PARALLEL = 1e-9


@dataclass(frozen=True, eq=False)
class Retarget:
    """What ties a model skeleton to a character's (float64 tensors).

    Attributes:
        pairs: (P, 2) long, (model joint, character joint) per mapped pair.
        difference: (M, 3, 3), D per model joint (identity where unmapped).
        model_reference: (M, 3, 3) local rotations of the model's reference pose.
        character_rest: (C, 3, 3) the character's rest local rotations.
        model_offsets (M, 3), character_offsets (C, 3): bone offsets, meters.
        model_parents, character_parents: parent indices.
        scale: character length per model length (hip heights).
        model_hips, character_hips: the hips on each side.
    """

    pairs: torch.Tensor
    difference: torch.Tensor
    model_reference: torch.Tensor
    character_rest: torch.Tensor
    model_offsets: torch.Tensor
    character_offsets: torch.Tensor
    model_parents: tuple[int, ...]
    character_parents: tuple[int, ...]
    scale: float
    model_hips: int
    character_hips: int

    # read for every joint of every answer: made once (the dataclass is frozen, its pairs never change)
    @functools.cached_property
    def model_to_character_index(self) -> dict[int, int]:
        return {int(m): int(c) for m, c in self.pairs}

    @functools.cached_property
    def character_to_model_index(self) -> dict[int, int]:
        return {int(c): int(m) for m, c in self.pairs}


def turn_between(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """The smallest rotation (3, 3) taking direction u (3,) onto direction v (3,)."""
    u, v = u / u.norm(), v / v.norm()
    axis = torch.linalg.cross(u, v)
    sin, cos = axis.norm(), torch.dot(u, v)
    if sin < _PARALLEL:
        if cos > 0:
            return torch.eye(3, dtype=u.dtype)
        other = torch.eye(3, dtype=u.dtype)[int(torch.argmin(u.abs()))]   # any axis across u: a half turn
        axis = torch.linalg.cross(u, other)
        return axis_angle_to_matrix(axis / axis.norm() * torch.pi)
    return axis_angle_to_matrix(axis / sin * torch.atan2(sin, cos))


def best_turn(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """The rotation (3, 3) taking directions u (N, 3) nearest onto v (N, 3) (Kabsch; N >= 1):
    with one direction, or all of them parallel, the smallest turn."""
    u = u / u.norm(dim=-1, keepdim=True)
    v = v / v.norm(dim=-1, keepdim=True)
    if len(u) == 1 or torch.linalg.cross(u[:1], u).norm(dim=-1).max() < 1e-3:
        return turn_between(u.sum(0), v.sum(0))
    m = v.T @ u                                                       # (3, 3): sum of v_i u_i^T
    left, _, right = torch.linalg.svd(m)
    fix = torch.diag(torch.tensor([1.0, 1.0, float(torch.det(left @ right))], dtype=u.dtype))
    return left @ fix @ right


def _yaw_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The turn about +Y (3, 3) taking horizontal direction a (3,) onto b (3,)."""
    flat = torch.tensor([1.0, 0.0, 1.0], dtype=a.dtype)
    return turn_between(a * flat, b * flat) if (a * flat).norm() > _PARALLEL and (b * flat).norm() > _PARALLEL \
        else torch.eye(3, dtype=a.dtype)


def _facing(positions: torch.Tensor, left: int, right: int) -> torch.Tensor:
    """Which way a pose (J, 3) faces: cross(left hip - right hip, up) (3,)."""
    across = positions[left] - positions[right]
    return torch.stack([-across[2], torch.zeros_like(across[0]), across[0]])


def _nearest_mapped(k: int, kids: list[list[int]], mapped: dict[int, int]) -> list[int]:
    """The first mapped joints on each way down from k (k itself if mapped)."""
    if k in mapped:
        return [k]
    return [d for c in kids[k] for d in _nearest_mapped(c, kids, mapped)]


def _beyond(c: int, kids: list[list[int]], positions: torch.Tensor, ends: dict) -> torch.Tensor | None:
    """The direction (3,) a character bone goes on past joint c: to its only child or its end site."""
    if len(kids[c]) == 1:
        return positions[kids[c][0]] - positions[c]
    return ends.get(c)


def _directions(m: int, model: tuple, character: tuple, mapped: dict[int, int]) -> tuple[list, list]:
    """Model directions (in the turned neutral pose) and character directions (in its rest pose)
    of the bones below model joint m, pair by pair."""
    m_kids, m_pos, m_rot, m_off = model
    c_kids, c_pos, c_ends = character
    u, v = [], []
    for k in m_kids[m]:
        below = _nearest_mapped(k, m_kids, mapped)
        pairs = [(m_pos[d] - m_pos[m], c_pos[mapped[d]] - c_pos[mapped[m]]) for d in below]
        if not below:   # nothing mapped below: the model's bone against where the character's goes on
            beyond = _beyond(mapped[m], c_kids, c_pos, c_ends)
            pairs = [] if beyond is None else [(m_rot[m] @ m_off[k], beyond)]
        for a, b in pairs:
            if a.norm() > 1e-6 and b.norm() > 1e-6:
                u.append(a)
                v.append(b)
    return u, v


def reference_pose(model_neutral: torch.Tensor, model_offsets: torch.Tensor, model_parents: Sequence[int],
                   character_rest: torch.Tensor, character_positions: torch.Tensor, character_parents: Sequence[int],
                   character_ends: dict, pairs: Sequence[tuple[int, int]], hips: tuple[int, int, int, int]) -> torch.Tensor:
    """The model's pose (M, 3, 3) global rotations that matches the character's rest pose.

    Args:
        model_neutral: (M, 3, 3) local rotations of the model's neutral pose.
        model_offsets: (M, 3); character_rest: (C, 3, 3) the character's rest global rotations;
            character_positions: (C, 3) its rest global positions; character_ends: {joint: (3,)
            end-site direction in the world} for the character's leaf joints.
        pairs: (model joint, character joint) of each mapped pair.
        hips: (model left, model right, character left, character right) upper legs, for facing.
    """
    g_n, p_n = forward_kinematics(model_neutral, torch.zeros(3, dtype=model_neutral.dtype), model_offsets,
                                  model_parents)
    yaw = _yaw_between(_facing(p_n, hips[0], hips[1]), _facing(character_positions, hips[2], hips[3]))
    g_n, p_n = yaw @ g_n, p_n @ yaw.T
    mapped = dict(pairs)
    model = (children_of(model_parents), p_n, g_n, model_offsets)
    character = (children_of(character_parents), character_positions, character_ends)
    turns = []
    for m, p in enumerate(model_parents):
        u, v = _directions(m, model, character, mapped) if m in mapped else ([], [])
        if u:
            turns.append(best_turn(torch.stack(u), torch.stack(v)))
        else:   # no bone of its own to point: it turns with its parent
            turns.append(turns[p] if p >= 0 else torch.eye(3, dtype=g_n.dtype))
    return torch.stack(turns) @ g_n


def rest_differences(reference: torch.Tensor, character_rest: torch.Tensor,
                     pairs: Sequence[tuple[int, int]]) -> torch.Tensor:
    """D (M, 3, 3) per model joint, ``R_ref(m)^T G_rest(c)`` for each pair (m, c), identity elsewhere:
    a mapped character joint's global rotation is its model joint's times D."""
    d = torch.eye(3, dtype=reference.dtype).repeat(len(reference), 1, 1)
    for m, c in pairs:
        d[m] = reference[m].T @ character_rest[c]
    return d


def hip_height_ratio(reference_positions: torch.Tensor, character_positions: torch.Tensor, hips: tuple[int, int],
                     ground: Sequence[tuple[int, int]]) -> float:
    """Character hip height over the model's, each above its lowest mapped foot or toe joint, in the
    matching poses (positions (M, 3) and (C, 3); ``hips`` and ``ground`` (model, character) pairs)."""
    model = reference_positions[hips[0], 1] - min(reference_positions[m, 1] for m, _ in ground)
    character = character_positions[hips[1], 1] - min(character_positions[c, 1] for _, c in ground)
    if model <= 0 or character <= 0:
        raise ValueError("the hips are not above the feet in the rest pose: is it a standing pose?")
    return float(character / model)


def build_retarget(model_neutral: torch.Tensor, model_offsets: torch.Tensor, model_parents: Sequence[int],
                   character_rest: torch.Tensor, character_root: torch.Tensor, character_offsets: torch.Tensor,
                   character_parents: Sequence[int], character_ends: dict, pairs: Sequence[tuple[int, int]],
                   legs: tuple[int, int, int, int], ground: Sequence[tuple[int, int]],
                   hips: tuple[int, int]) -> Retarget:
    """The :class:`Retarget` of a mapping.

    Args:
        model_neutral: (M, 3, 3) the model's neutral pose, local; character_rest: (C, 3, 3) the
            character's rest pose, local; character_root: (3,) its rest root position.
        character_ends: {joint: (3,) end-site offset in the joint's frame}.
        pairs: mapped (model joint, character joint); legs: (model left, model right,
            character left, character right) upper legs; ground: mapped (model, character)
            foot and toe pairs; hips: (model hips, character hips).
    """
    dt = torch.float64
    model_neutral, model_offsets = model_neutral.to(dt), model_offsets.to(dt)
    character_rest, character_offsets = character_rest.to(dt), character_offsets.to(dt)
    g_c, p_c = forward_kinematics(character_rest, character_root.to(dt), character_offsets, character_parents)
    ends = {j: g_c[j] @ torch.as_tensor(e, dtype=dt) for j, e in character_ends.items()}
    reference = reference_pose(model_neutral, model_offsets, model_parents, g_c, p_c, character_parents, ends,
                               pairs, legs)
    p_ref = global_positions(reference, torch.zeros(3, dtype=dt), model_offsets, model_parents)
    scale = hip_height_ratio(p_ref, p_c, hips, ground)
    return Retarget(torch.tensor(list(pairs), dtype=torch.long).reshape(-1, 2),
                    rest_differences(reference, g_c, pairs), global_to_local(reference, model_parents),
                    character_rest, model_offsets, character_offsets, tuple(model_parents),
                    tuple(character_parents), scale, hips[0], hips[1])


def model_to_character(local_rotations: torch.Tensor, root_positions: torch.Tensor,
                       rt: Retarget) -> tuple[torch.Tensor, torch.Tensor]:
    """The model's motion -> the character's.

    Args:
        local_rotations: (..., M, 3, 3) the model's local rotations; root_positions: (..., 3).

    Returns:
        the character's local rotations (..., C, 3, 3) (rest ones on unmapped joints) and root
        positions (..., 3), with the hips at ``scale`` times the model's.
    """
    g_m = local_to_global(local_rotations.to(torch.float64), rt.model_parents)
    from_c = rt.character_to_model_index
    rest = rt.character_rest.expand(*g_m.shape[:-3], -1, -1, -1)
    grot: list[torch.Tensor] = []
    for c, p in enumerate(rt.character_parents):
        m = from_c.get(c)
        if m is not None:
            grot.append(g_m[..., m, :, :] @ rt.difference[m])
        else:
            grot.append(rest[..., c, :, :] if p < 0 else grot[p] @ rest[..., c, :, :])
    g_c = torch.stack(grot, dim=-3)
    local = global_to_local(g_c, rt.character_parents)
    return local, place_root(local, rt.scale * root_positions.to(torch.float64), rt)


def place_root(local_rotations: torch.Tensor, hips: torch.Tensor, rt: Retarget) -> torch.Tensor:
    """The character's root positions (..., 3) that put its hips at ``hips`` (..., 3), given its local
    rotations (..., C, 3, 3): the root itself where it is the hips, else the bones above the hips
    (a root bone on the floor) carried along."""
    if rt.character_hips == 0:
        return hips.clone()
    _, p = forward_kinematics(local_rotations, torch.zeros_like(hips), rt.character_offsets, rt.character_parents)
    return hips - p[..., rt.character_hips, :]


def character_to_model(local_rotations: torch.Tensor, root_positions: torch.Tensor,
                       rt: Retarget) -> tuple[torch.Tensor, torch.Tensor]:
    """The character's motion -> the model's: local rotations (..., C, 3, 3) and root positions
    (..., 3) -> the model's local rotations (..., M, 3, 3) (reference ones on unmapped joints)
    and root positions (..., 3), its hips at the character's over ``scale``."""
    g_c, p_c = forward_kinematics(local_rotations.to(torch.float64), root_positions.to(torch.float64),
                                  rt.character_offsets, rt.character_parents)
    to_c = rt.model_to_character_index
    ref = rt.model_reference.expand(*g_c.shape[:-3], -1, -1, -1)
    grot: list[torch.Tensor] = []
    for m, p in enumerate(rt.model_parents):
        c = to_c.get(m)
        if c is not None:
            grot.append(g_c[..., c, :, :] @ rt.difference[m].T)
        else:
            grot.append(ref[..., m, :, :] if p < 0 else grot[p] @ ref[..., m, :, :])
    g_m = torch.stack(grot, dim=-3)
    return global_to_local(g_m, rt.model_parents), p_c[..., rt.character_hips, :] / rt.scale


def character_to_model_rotations(global_rotations: torch.Tensor, joints: torch.Tensor,
                                 rt: Retarget) -> torch.Tensor:
    """Global orientations (..., 3, 3) of mapped character joints ``joints`` (...) -> their model
    joints' global orientations (G_c D^T)."""
    from_c = rt.character_to_model_index
    model = torch.tensor([from_c[int(c)] for c in joints.flatten()], dtype=torch.long).reshape(joints.shape)
    return global_rotations.to(torch.float64) @ rt.difference[model].transpose(-1, -2)
