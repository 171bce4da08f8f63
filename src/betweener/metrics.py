"""The evaluation metrics of contracts.md, on global joint quantities.

- L2P: mean Euclidean distance (m) between predicted and true global joint
  positions over the entries whose position was not given (keyframe frames
  and position-constrained entries are excluded).
- GeoR: mean geodesic angle (rad) ``arccos((tr(R̂ᵀR) - 1) / 2)`` between
  predicted and true global orientations over the entries whose orientation
  was not given.
- Constraint L2P / GeoR: the same distances on the constrained entries
  alone (keyframes excluded), against the constraint's (possibly moved) value.

Every mean is pooled: each evaluated (window, frame, joint) entry counts
once, so a batch or a whole test set is averaged the same way. Use
:class:`MetricTotals` to pool over many batches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from .constraints import Masks
from .rotations import matrix_geodesic_distance

NAMES = ("l2p", "geor", "constraint_l2p", "constraint_geor")


def position_errors(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(..., 3), (..., 3) -> (...) Euclidean distances."""
    return (predicted - target).norm(dim=-1)


def rotation_errors(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3), (..., 3, 3) -> (...) geodesic angles in radians.

    In float64: the arccos clamp that keeps training gradients finite would
    add up to 5e-4 rad to every float32 entry.
    """
    return matrix_geodesic_distance(predicted.double(), target.double())


def masked_sum(errors: torch.Tensor, mask: torch.Tensor) -> tuple[float, int]:
    """Sum and count of ``errors`` where ``mask`` is set."""
    return float(errors[mask].double().sum()), int(mask.sum())


@dataclass
class MetricTotals:
    """Pooled sums and counts of the four metrics over any number of batches."""

    sums: dict[str, float] = field(default_factory=lambda: dict.fromkeys(NAMES, 0.0))
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(NAMES, 0))

    def add(self, pred_positions: torch.Tensor, pred_rotations: torch.Tensor,
            true_positions: torch.Tensor, true_rotations: torch.Tensor, masks: Masks,
            target_positions: torch.Tensor | None = None, target_rotations: torch.Tensor | None = None) -> None:
        """Add one batch.

        Args:
            pred_positions, true_positions: (B, T, J, 3); pred_rotations, true_rotations: (B, T, J, 3, 3).
            masks: the constraint set the prediction was given.
            target_positions, target_rotations: constraint values where they differ
                from the truth (the OOD protocol); default: the truth.
        """
        target_positions = true_positions if target_positions is None else target_positions
        target_rotations = true_rotations if target_rotations is None else target_rotations
        sparse = masks.constrained()
        pos_err = position_errors(pred_positions, true_positions)
        rot_err = rotation_errors(pred_rotations, true_rotations)
        parts = {
            "l2p": masked_sum(pos_err, ~masks.position),
            "geor": masked_sum(rot_err, ~masks.rotation),
            "constraint_l2p": masked_sum(position_errors(pred_positions, target_positions), sparse.position),
            "constraint_geor": masked_sum(rotation_errors(pred_rotations, target_rotations), sparse.rotation),
        }
        for name, (s, c) in parts.items():
            self.sums[name] += s
            self.counts[name] += c

    def result(self) -> dict[str, float]:
        """Each metric's pooled mean (NaN where no entry was evaluated)."""
        return {n: self.sums[n] / self.counts[n] if self.counts[n] else math.nan for n in NAMES}


def evaluate(pred_positions, pred_rotations, true_positions, true_rotations, masks: Masks,
             target_positions=None, target_rotations=None) -> dict[str, float]:
    """The four metrics of one batch (see MetricTotals.add for the arguments)."""
    totals = MetricTotals()
    totals.add(pred_positions, pred_rotations, true_positions, true_rotations, masks,
               target_positions, target_rotations)
    return totals.result()
