"""The evaluation's constraint protocols (contracts.md).

``in-distribution`` (5% positions and rotations), ``ood`` (1%, positions
moved by up to 0.28 m and rotations turned by up to 0.5 rad, errors measured
against the moved values) and the sweep ``ratio-0``, ``ratio-10``,
``ratio-15``, ``ratio-20`` (percent).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from betweener.models.masks import Masks, keyframe_masks, move_constraints


@dataclass(frozen=True)
class Protocol:
    """An evaluation constraint protocol (contracts.md)."""

    name: str
    probability: float
    position_offset: float = 0.0   # max length of the random move of each position, m
    rotation_angle: float = 0.0    # max angle of the random turn of each rotation, rad


PROTOCOLS = {
    "in-distribution": Protocol("in-distribution", 0.05),
    "ood": Protocol("ood", 0.01, position_offset=0.28, rotation_angle=0.5),
    "ratio-0": Protocol("ratio-0", 0.0),
    "ratio-10": Protocol("ratio-10", 0.10),
    "ratio-15": Protocol("ratio-15", 0.15),
    "ratio-20": Protocol("ratio-20", 0.20),
}


def protocol(name: str) -> Protocol:
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown protocol '{name}'; choose one of {', '.join(PROTOCOLS)}") from None


def sample_eval_constraints(positions: torch.Tensor, rotations: torch.Tensor, proto: Protocol,
                            generator: torch.Generator) -> tuple[Masks, torch.Tensor, torch.Tensor]:
    """Constraints for evaluation windows under a protocol.

    Args:
        positions: (B, T, J, 3) true global positions; rotations: (B, T, J, 3, 3).

    Returns:
        masks (keyframes at the ends; interior position and rotation entries
        each with the protocol's probability, no contacts), and the target
        positions and rotations: the truth, moved on constrained entries as
        the protocol says (the truth itself elsewhere).
    """
    b, t, j = positions.shape[:3]
    masks = keyframe_masks(b, t, j, device=positions.device)
    draws = torch.rand(2, b, t, j, generator=generator) < proto.probability
    draws[:, :, [0, -1]] = False
    draws = draws.to(positions.device)
    masks = Masks(masks.keyframes, masks.position | draws[0], masks.rotation | draws[1], masks.contact)
    target_pos, target_rot = move_constraints(positions, rotations, draws[0], draws[1], proto.position_offset,
                                              proto.rotation_angle, generator)
    return masks, target_pos, target_rot
