"""Constraint masks: which (frame, joint) values are given.

A constraint set is a :class:`Masks`: keyframes (whole poses, always the
first and last frame) plus sparse joint-level entries for global positions,
global orientations and foot contacts. Keyframe frames are set in every
mask on every joint.

Training (:func:`sample_training_masks`) draws p uniformly in [0, p_max]
per window (p_max = 10%, the paper's section 5); every interior (frame,
joint) entry is then a position constraint with probability p, and,
independently, a rotation constraint and (feet only) a contact constraint.
A share ``keyframes_only`` of windows instead gets p = 0, the keyframes
alone: under p ~ U(0, 10%) only about 1% of 20-frame windows of 21 joints
draw no interior constraint, so that case is otherwise all but unseen.
The evaluation's protocols are in evaluation/protocols.py; requests
(``betweener.request/1``) become masks in rig/request.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from betweener.core.rotations import axis_angle_to_matrix


@dataclass
class Masks:
    """Which entries are given, each (B, T, J) bool, and the keyframes (B, T) bool."""

    keyframes: torch.Tensor
    position: torch.Tensor
    rotation: torch.Tensor
    contact: torch.Tensor

    def to(self, device) -> "Masks":
        return Masks(self.keyframes.to(device), self.position.to(device), self.rotation.to(device),
                     self.contact.to(device))

    def keyframes_only(self) -> "Masks":
        """These masks without their sparse position and rotation constraints (contact entries kept)."""
        key = self.keyframes[..., None]
        return Masks(self.keyframes, self.position & key, self.rotation & key, self.contact)

    def constrained(self) -> "Masks":
        """The sparse constraints alone: these masks without the keyframe frames."""
        interior = ~self.keyframes[..., None]
        return Masks(torch.zeros_like(self.keyframes), self.position & interior,
                     self.rotation & interior, self.contact & interior)


def keyframe_masks(batch: int, frames: int, joints: int, keyframes=(0, -1), device=None) -> Masks:
    """Masks with only whole-pose keyframes (default: first and last frame)."""
    key = torch.zeros(batch, frames, dtype=torch.bool, device=device)
    key[:, list(keyframes)] = True
    full = key[..., None].expand(batch, frames, joints).clone()
    return Masks(key, full, full.clone(), full.clone())


def sample_training_masks(batch: int, frames: int, joints: int, feet: tuple[int, ...], p_max: float = 0.1,
                          generator: torch.Generator | None = None, device=None,
                          keyframes_only: float = 0.0) -> Masks:
    """Keyframes at the ends plus random interior constraints (see the module docstring)."""
    masks = keyframe_masks(batch, frames, joints, device=device)
    p = torch.rand(batch, 1, 1, generator=generator) * p_max                     # (B, 1, 1)
    if keyframes_only > 0:  # drawn only when asked: older runs resume on the same random stream
        p = torch.where(torch.rand(batch, 1, 1, generator=generator) < keyframes_only, 0.0, p)
    draws = torch.rand(3, batch, frames, joints, generator=generator) < p        # (3, B, T, J)
    draws[:, :, [0, -1]] = False
    is_foot = torch.zeros(joints, dtype=torch.bool)
    is_foot[list(feet)] = True
    draws[2] &= is_foot
    draws = draws.to(device)
    return Masks(masks.keyframes, masks.position | draws[0], masks.rotation | draws[1], masks.contact | draws[2])


def position_set(keyframes: torch.Tensor, joints: int, p, generator: torch.Generator,
                 exclude: torch.Tensor | None = None) -> Masks:
    """Keyframes (B, T) plus interior position constraints drawn with probability ``p`` (a float or
    (B, 1, 1)) per entry, none where ``exclude`` (B, T, J) is set: a set A that makes a base motion."""
    b, t = keyframes.shape
    draws = torch.rand(b, t, joints, generator=generator) < p                        # (B, T, J)
    draws[:, [0, -1]] = False
    if exclude is not None:
        draws &= ~exclude
    full = keyframes[..., None].expand(b, t, joints)
    return Masks(keyframes, full | draws, full.clone(), full.clone())


def move_constraints(positions: torch.Tensor, rotations: torch.Tensor, position_mask: torch.Tensor,
                     rotation_mask: torch.Tensor, max_offset: float, max_angle: float,
                     generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Constraint values moved off the motion (the OOD protocol's perturbation).

    Args:
        positions: (B, T, J, 3); rotations: (B, T, J, 3, 3) global orientations.
        position_mask, rotation_mask: (B, T, J) bool, the entries to move.
        max_offset: each masked position moves by a length uniform in [0, max_offset] m
            in a uniformly random direction (0: positions unchanged).
        max_angle: each masked rotation turns by an angle uniform in [0, max_angle] rad
            about a uniformly random global axis (0: rotations unchanged).

    Returns:
        the moved positions and rotations, equal to the inputs off the masks.
    """
    b, t, j = positions.shape[:3]
    if max_offset > 0:
        direction = torch.randn(b, t, j, 3, generator=generator, dtype=positions.dtype).to(positions.device)
        direction = direction / direction.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        length = torch.rand(b, t, j, 1, generator=generator, dtype=positions.dtype).to(positions.device) * max_offset
        positions = positions + torch.where(position_mask[..., None], direction * length, torch.zeros_like(positions))
    if max_angle > 0:
        axis = torch.randn(b, t, j, 3, generator=generator, dtype=rotations.dtype).to(rotations.device)
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        angle = torch.rand(b, t, j, 1, generator=generator, dtype=rotations.dtype).to(rotations.device) * max_angle
        rotations = torch.where(rotation_mask[..., None, None], axis_angle_to_matrix(axis * angle) @ rotations,
                                rotations)
    return positions, rotations
