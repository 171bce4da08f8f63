"""Foot contact labels from foot speed and height.

A foot is in contact on a frame when the foot joint or any joint below it
(the toes) is both slow and low:

- speed: the joint's speed, by central differences over the frames, is under
  ``speed`` (m/s);
- height: the joint's height above the floor is under ``height`` (m) plus
  that joint's rest height, where the floor is the take's lowest foot height
  (a low percentile over all frames and foot joints, so a stray frame does
  not set it) and a joint's rest height is its own low percentile above the
  floor: the ankle of a standing foot sits higher than its toe.

The thresholds are tuned on the Bandai-Namco takes (see docs/data.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from betweener.core.skeleton import Skeleton

POSE_CONTACT_HEIGHT = 0.065  # m; on the validation frames' labels 97% right, against 91% at 0.1 m


def pose_contacts(global_positions, skeleton: Skeleton, height: float = POSE_CONTACT_HEIGHT):
    """Contacts of a pose seen alone (a keyframe: no speed to go by), as the training labels would
    have them: a foot is planted when the lowest joint of its subtree is under ``height`` (Y up).

    Args:
        global_positions: (..., J, 3) torch tensor, meters.

    Returns:
        (..., J) float, 1 or 0 on the feet, 0 on every other joint.
    """
    import torch

    out = torch.zeros(global_positions.shape[:-1], dtype=global_positions.dtype, device=global_positions.device)
    for foot in skeleton.feet:
        lowest = global_positions[..., skeleton.subtree(foot), 1].amin(-1)
        out[..., foot] = (lowest < height).to(out.dtype)
    return out


@dataclass(frozen=True)
class ContactThresholds:
    speed: float = 0.6        # m/s; a planted foot moves less than 2 cm/frame at 30 fps
    height: float = 0.05      # m above the joint's rest height
    percentile: float = 2.0   # low percentile that sets the floor and rest heights


def foot_contacts(global_positions: np.ndarray, skeleton: Skeleton, fps: float,
                  thresholds: ContactThresholds = ContactThresholds(), up_axis: int = 1) -> np.ndarray:
    """Contact labels (T, F) in {0, 1} for the skeleton's feet (F = len(skeleton.feet)).

    Args:
        global_positions: (T, J, 3) global joint positions in meters, Y up.
    """
    t = global_positions.shape[0]
    if not skeleton.feet:
        return np.zeros((t, 0))
    if t < 2:
        return np.ones((t, len(skeleton.feet)))
    groups = [skeleton.subtree(f) for f in skeleton.feet]
    joints = sorted({j for g in groups for j in g})
    height = global_positions[:, joints, up_axis]  # (T, K)
    floor = np.percentile(height, thresholds.percentile)
    rest = np.percentile(height, thresholds.percentile, axis=0) - floor  # (K,)
    low = (height - floor) < (rest + thresholds.height)
    speed = np.linalg.norm(np.gradient(global_positions[:, joints], axis=0), axis=-1) * fps  # (T, K)
    planted = low & (speed < thresholds.speed)
    column = {j: k for k, j in enumerate(joints)}
    return np.stack([planted[:, [column[j] for j in g]].any(axis=1) for g in groups], axis=1).astype(np.float64)
