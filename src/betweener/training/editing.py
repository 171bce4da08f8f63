"""Training pairs and the base-motion loss of SKEL-Betweener* (section 4.1, eq. 14).

Each window gets two disjoint constraint sets: A makes the base motion, B
edits it. The loss is L_ME = L_SB + w_BM * L_BM: L_BM measures the edited
motion against the base motion, frame by frame, with the weight w_ME of
:func:`preservation_weights`: 0 on a frame with a constraint of set B,
rising linearly to 1 at ``ramp`` frames from the nearest one, so a
constraint may change the motion around it while the rest keeps the base.
"""

from __future__ import annotations

import torch

from betweener.core.rotations import matrix_geodesic_distance, quaternion_to_matrix
from betweener.models.base_motion import Base, edit_distance
from betweener.models.masks import Masks, position_set, sample_training_masks
from betweener.models.skel_betweener import LossWeights, Outputs


def sample_edit_masks(batch: int, frames: int, joints: int, feet: tuple[int, ...], p_max: float = 0.1,
                      generator: torch.Generator | None = None) -> tuple[Masks, Masks]:
    """Two disjoint constraint sets on the same windows (section 4.1): (A, B).

    B is a training set as for SKEL-Betweener (positions, orientations,
    contacts; constraints.sample_training_masks); A holds positions only, at
    a ratio uniform in [0, p_max] per window, on interior entries where B has
    neither a position nor an orientation. Both carry the keyframes.
    """
    b_masks = sample_training_masks(batch, frames, joints, feet, p_max, generator)
    p = torch.rand(batch, 1, 1, generator=generator) * p_max                         # (B, 1, 1)
    return position_set(b_masks.keyframes, joints, p, generator, b_masks.position | b_masks.rotation), b_masks


def preservation_weights(masks: Masks, ramp: float = 5.0) -> torch.Tensor:
    """w_ME of eq. 14, (B, T): 0 on frames with a sparse constraint, 1 from ``ramp`` frames away."""
    return (edit_distance(masks) / ramp).clamp(max=1.0)


def base_motion_loss(out: Outputs, base: Base, weights: torch.Tensor, loss: LossWeights) -> torch.Tensor:
    """L_BM (eq. 14): the FK motion's positions (L2) and orientations (geodesic) against the base
    motion's, each frame weighted by ``weights`` (B, T), at the reconstruction loss's weights."""
    pos_err = (out.fk_positions - base[0]).norm(dim=-1)                                # (B, T, J)
    rot_err = matrix_geodesic_distance(out.fk_rotations, quaternion_to_matrix(base[1]))
    w = weights[..., None]                                                             # (B, T, 1)
    return (w * (loss.position * pos_err + loss.rotation * rot_err)).mean()
