"""The evaluation metrics of contracts.md, on global joint quantities.

- L2P: mean Euclidean distance (m) between predicted and true global joint
  positions over the entries whose position was not given (keyframe frames
  and position-constrained entries are excluded).
- GeoR: mean geodesic angle (rad) ``arccos((tr(R̂ᵀR) - 1) / 2)`` between
  predicted and true global orientations over the entries whose orientation
  was not given.
- Constraint L2P / GeoR: the same distances on the constrained entries
  alone (keyframes excluded), against the constraint's (possibly moved) value.

- Foot skating: mean horizontal speed (cm/frame) of a foot joint over the
  frame steps where its ground-truth contact is on at both ends.
- Jerk: mean norm (cm/frame^3) of the third differences over frames of the
  predicted global positions, every joint; the truth's is the reference
  (jitter shows here first).
- NPSS (normalised power spectrum similarity, Gopalakrishnan et al. 2019,
  as the LAFAN1 benchmark code computes it, power = Re(FFT)^2): per feature
  (each global quaternion component of each joint), the earth mover's
  distance between the normalised power spectra over time of prediction
  and truth, averaged
  with the truth's total power as weights. Lower is better; 0 for equal
  spectra.

Every mean is pooled: each evaluated (window, frame, joint) entry counts
once, so a batch or a whole test set is averaged the same way. Use
:class:`MetricTotals` to pool over many batches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from betweener.core.rotations import matrix_geodesic_distance, matrix_to_quaternion
from betweener.models.masks import Masks

NAMES = ("l2p", "geor", "constraint_l2p", "constraint_geor", "foot_skating", "npss", "jerk")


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
            target_positions: torch.Tensor | None = None, target_rotations: torch.Tensor | None = None,
            true_contacts: torch.Tensor | None = None, feet=()) -> None:
        """Add one batch.

        Args:
            pred_positions, true_positions: (B, T, J, 3); pred_rotations, true_rotations: (B, T, J, 3, 3).
            masks: the constraint set the prediction was given.
            target_positions, target_rotations: constraint values where they differ
                from the truth (the OOD protocol); default: the truth.
            true_contacts: (B, T, J) ground-truth contacts of the ``feet``; with them the
                batch also counts foot skating and NPSS (left NaN otherwise).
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
        if true_contacts is not None:
            parts["foot_skating"] = foot_skating(pred_positions, true_contacts, feet)
            b, t = pred_rotations.shape[:2]
            quats = [continuous_quaternions(matrix_to_quaternion(r.double())).reshape(b, t, -1)
                     for r in (pred_rotations, true_rotations)]
            parts["npss"] = npss(*quats)
            parts["jerk"] = mean_jerk(pred_positions)
        for name, (total, count) in parts.items():
            self.sums[name] += total
            self.counts[name] += count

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


def foot_skating(positions: torch.Tensor, contacts: torch.Tensor, feet) -> tuple[float, int]:
    """Summed horizontal foot speed (cm/frame) over the frame steps in true contact, and their count.

    Args:
        positions: (B, T, J, 3) predicted global positions, meters (Y up).
        contacts: (B, T, J) ground-truth contact labels (only ``feet`` are read).
        feet: foot joint indices.
    """
    feet = list(feet)
    step = positions[:, 1:, feet] - positions[:, :-1, feet]                   # (B, T-1, F, 3)
    speed = 100.0 * step[..., [0, 2]].double().norm(dim=-1)                   # (B, T-1, F), cm/frame
    planted = (contacts[:, 1:, feet] > 0.5) & (contacts[:, :-1, feet] > 0.5)
    return masked_sum(speed, planted)


def jerk_norms(positions: torch.Tensor) -> torch.Tensor:
    """(B, T-3, J) norms (cm/frame^3, float64) of the third differences of positions (B, T, J, 3) over frames."""
    p = positions.double()
    return 100.0 * (p[:, 3:] - 3 * p[:, 2:-1] + 3 * p[:, 1:-2] - p[:, :-3]).norm(dim=-1)


def mean_jerk(positions: torch.Tensor) -> tuple[float, int]:
    """Summed jerk_norms of positions (B, T, J, 3), and their count."""
    jerk = jerk_norms(positions)
    return float(jerk.sum()), jerk.numel()


def npss(predicted: torch.Tensor, target: torch.Tensor) -> tuple[float, float]:
    """Power-weighted sum of the spectra's EMD, and the sum of the weights (pool, then divide).

    Args:
        predicted, target: (B, T, F) features over time (for the metric: the
            global quaternions, (B, T, J, 4) flattened to F = 4 J, on one hemisphere
            over time so that q and -q do not read as a jump).
    """
    def spectra(x):
        # the square of the FFT's real part, as the reference code computes the power
        power = torch.fft.fft(x.double(), dim=1).real ** 2                     # (B, T, F)
        total = power.sum(dim=1)                                               # (B, F)
        return power / total.clamp(min=1e-300)[:, None], total

    p_pred, _ = spectra(predicted)
    p_true, weight = spectra(target)
    emd = (p_pred.cumsum(dim=1) - p_true.cumsum(dim=1)).abs().sum(dim=1)      # (B, F)
    return float((emd * weight).sum()), float(weight.sum())


def continuous_quaternions(q: torch.Tensor) -> torch.Tensor:
    """(B, T, J, 4) -> the same rotations with each quaternion on the previous frame's hemisphere."""
    q = q.clone()
    for t in range(1, q.shape[1]):
        flip = (q[:, t] * q[:, t - 1]).sum(-1, keepdim=True) < 0
        q[:, t] = torch.where(flip, -q[:, t], q[:, t])
    return q
