"""Base motions of SKEL-Betweener* (section 4): what an editing model starts from.

A base motion is a window's global positions, orientations and contacts:
the released model's answer to a constraint set A (section 4.1), another
clip (the paper's ablation), or the truth (Table 2's row).
"""

from __future__ import annotations

from dataclasses import replace

import torch

from betweener.core.rotations import matrix_to_quaternion
from betweener.models.masks import Masks
from betweener.models.skel_betweener import Inputs

Base = tuple[torch.Tensor, torch.Tensor, torch.Tensor]  # global positions, orientations (quaternions), contacts


@torch.no_grad()
def base_from_model(model, inputs: Inputs) -> Base:
    """The base motion an inbetweening model makes from ``inputs`` (set A): its FK motion."""
    out = model(inputs)
    return (out.fk_positions.float(), matrix_to_quaternion(out.fk_rotations.float()), out.contacts.float())


def random_bases(w) -> Base:
    """The ablation's base motion (Agrawal et al. 2023): another clip of the batch, each window
    taking the next one's ground truth (windows are canonical, so they start alike)."""
    return tuple(x.roll(1, dims=0) for x in (w.positions, w.rotations, w.contacts))


def truth_bases(w) -> Base:
    """The ground truth as the base motion (Table 2's SKEL-Betweener* row)."""
    return w.positions, w.rotations, w.contacts


def edit_distance(masks: Masks) -> torch.Tensor:
    """(B, T) frames from each frame to the nearest frame with a sparse position or orientation
    constraint (keyframes not counted); a large number where a window has none."""
    sparse = masks.constrained()
    edited = (sparse.position | sparse.rotation).any(dim=-1)                          # (B, T)
    t = edited.shape[1]
    frames = torch.arange(t, device=edited.device, dtype=torch.float32)
    apart = (frames[:, None] - frames[None, :]).abs()                                 # (T, T)
    apart = torch.where(edited[:, None, :], apart, torch.full_like(apart, float(10 * t + 10)))  # (B, T, T)
    return apart.amin(dim=-1)


def with_base(inputs: Inputs, base: Base) -> Inputs:
    """The same inputs with a base motion (for an editing model)."""
    return replace(inputs, base=base)
