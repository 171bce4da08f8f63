"""Generated motion for tests: a LAFAN1-shaped skeleton with a procedural walk."""

from __future__ import annotations

import numpy as np

from betweener.formats.bvh import Bvh, format_bvh

# LAFAN1's 22 joints and hierarchy, with plausible bone offsets (cm)
LAFAN1_JOINTS = [
    ("Hips", -1, (0, 0, 0)),
    ("LeftUpLeg", 0, (10, -4, 0)), ("LeftLeg", 1, (0, -43, 0)), ("LeftFoot", 2, (0, -42, 0)), ("LeftToe", 3, (0, -6, 13)),
    ("RightUpLeg", 0, (-10, -4, 0)), ("RightLeg", 5, (0, -43, 0)), ("RightFoot", 6, (0, -42, 0)), ("RightToe", 7, (0, -6, 13)),
    ("Spine", 0, (0, 10, 0)), ("Spine1", 9, (0, 12, 0)), ("Spine2", 10, (0, 12, 0)),
    ("Neck", 11, (0, 14, 0)), ("Head", 12, (0, 10, 0)),
    ("LeftShoulder", 11, (4, 12, 0)), ("LeftArm", 14, (14, 0, 0)), ("LeftForeArm", 15, (28, 0, 0)), ("LeftHand", 16, (25, 0, 0)),
    ("RightShoulder", 11, (-4, 12, 0)), ("RightArm", 18, (-14, 0, 0)), ("RightForeArm", 19, (-28, 0, 0)), ("RightHand", 20, (-25, 0, 0)),
]


def lafan1_like_bvh(frames: int = 120, seed: int = 0) -> str:
    """A BVH text in LAFAN1's layout: root ``Xposition Yposition Zposition
    Zrotation Yrotation Xrotation``, other joints ``Zrotation Yrotation
    Xrotation``, centimeters, 30 fps, walking forward along +Z."""
    rng = np.random.default_rng(seed)
    names = [n for n, _, _ in LAFAN1_JOINTS]
    parents = np.array([p for _, p, _ in LAFAN1_JOINTS], dtype=np.int64)
    offsets = np.array([o for _, _, o in LAFAN1_JOINTS], dtype=np.float64) * 0.01
    rot = ("Zrotation", "Yrotation", "Xrotation")
    channels = [("Xposition", "Yposition", "Zposition") + rot] + [rot] * (len(names) - 1)
    t = np.arange(frames) / 30.0
    phase = 2 * np.pi * (1.0 + 0.2 * rng.random()) * t
    heading = 20 * rng.standard_normal() + 10 * np.sin(0.3 * t)
    motion = np.zeros((frames, 3 + 3 * len(names)))
    speed = 1.2 + 0.3 * rng.random()
    motion[:, 0] = speed * t * np.sin(np.deg2rad(heading))  # meters: the Bvh holds meters
    motion[:, 2] = speed * t * np.cos(np.deg2rad(heading))
    motion[:, 1] = 0.97 + 0.015 * np.cos(2 * phase)
    motion[:, 4] = heading  # Yrotation of the root
    for j, name in enumerate(names[1:], start=1):
        col = 3 + 3 * j
        swing = {"LeftUpLeg": 25, "RightUpLeg": -25, "LeftLeg": 20, "RightLeg": -20,
                 "LeftArm": -15, "RightArm": 15}.get(name, 3)
        motion[:, col + 2] = swing * np.sin(phase) + rng.normal(0, 0.5, frames)  # Xrotation
        motion[:, col] = 2 * np.sin(phase + j)  # Zrotation
    motion[:, 3 + 3 * 3 + 2] = np.clip(motion[:, 3 + 3 * 3 + 2], -10, 10)
    motion[:, 3:] = np.round(motion[:, 3:], 4)
    return format_bvh(Bvh(names, parents, offsets, channels, {4: np.zeros(3), 8: np.zeros(3), 13: np.zeros(3),
                                                              17: np.zeros(3), 21: np.zeros(3)},
                          1 / 30, motion), unit="cm")
