"""The network's response to sparse constraints, smoothed in time before the exact post-pass.

Given a constraint far from the motion (a hand dragged 25 cm), the network
reaches for it within a frame or two: the body's response is sound in the
large but pops at the constrained frame (the dragged hand's mean jerk over a
30-frame shot 4.2-6.6x what it was before the drag, with the exact
post-pass on). The post-pass puts the constrained joints where they go by
its least-jerk corrections anyway, so the network need only give the body's
response: here that response, the turn of every joint and the shift of the
root between the network's motion with the constraints and its motion from
the keyframes alone, is blurred over time (a Gaussian of ``SIGMA`` frames)
and laid back on the keyframes-only motion. The motion's own detail (the
keyframes-only pass) is untouched. With ``options.exact`` (the rig's
default) the post-pass then meets the constraints; without it, it meets
what the network's raw motion reached (``inference.Inbetweener.run``), so
the blur takes the pop out without taking the network any farther from its
constraints.

Shapes: local rotation matrices (..., T, J, 3, 3), root positions
(..., T, 3), keyframes (..., T) bool; float64, NumPy inside (kinematics_np)
and torch tensors in and out.
"""

from __future__ import annotations

import numpy as np
import torch

from betweener.core import kinematics_np as kn

SIGMA = 2.0     # frames: the Gaussian over which the response is spread


def smooth_response(base_local: torch.Tensor, local: torch.Tensor, base_root: torch.Tensor, root: torch.Tensor,
                    keyframes: torch.Tensor, sigma: float = SIGMA) -> tuple[torch.Tensor, torch.Tensor]:
    """Local rotations (..., T, J, 3, 3) and root positions (..., T, 3): the keyframes-only motion
    (``base_local``, ``base_root``) with the response of the constrained one (``local``, ``root``)
    blurred over time by a Gaussian of ``sigma`` frames; on keyframes (..., T) the keyframes-only
    motion bit for bit (both motions have the keyframes there)."""
    b_l, l, b_r, r = (x.detach().cpu().double().numpy() for x in (base_local, local, base_root, root))
    key = keyframes.cpu().numpy().astype(bool)
    turn = kn.matrix_to_axis_angle(kn.transpose(b_l) @ l)                         # (..., T, J, 3)
    turn, shift = _blur(turn, key, sigma, axis=-3), _blur(r - b_r, key, sigma, axis=-2)
    out = b_l @ kn.axis_angle_to_matrix(turn)
    out[key] = b_l[key]
    out_root = b_r + shift
    out_root[key] = b_r[key]
    return torch.from_numpy(out).to(local.dtype), torch.from_numpy(out_root).to(root.dtype)


def _blur(x: np.ndarray, keyframes: np.ndarray, sigma: float, axis: int) -> np.ndarray:
    """``x`` blurred along its frame ``axis`` by a normalised Gaussian of ``sigma`` frames, as zero
    beyond the window's ends (a response is zero at the keyframes that end a window), then zero on
    keyframes."""
    x = np.moveaxis(x, axis, -1)                                                    # (..., T)
    t, reach = x.shape[-1], int(3 * sigma)
    taps = np.exp(-0.5 * (np.arange(-reach, reach + 1) / sigma) ** 2)
    taps /= taps.sum()
    out = np.zeros_like(x)
    for k, w in zip(range(-reach, reach + 1), taps):  # out[f] += w x[f + k]
        if abs(k) < t:
            out[..., max(0, -k):t - max(0, k)] += w * x[..., max(0, k):t - max(0, -k)]
    out = np.moveaxis(out, -1, axis)
    out[keyframes] = 0.0
    return out


def smooth_response_quaternions(base_q: torch.Tensor, q: torch.Tensor, base_root: torch.Tensor, root: torch.Tensor,
                                keyframes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``smooth_response`` on one motion given as local quaternions (T, J, 4) float64, roots (T, 3)
    and keyframes (T,) bool; on keyframes the constrained motion's quaternions bit for bit."""
    b = kn.quaternion_to_matrix(base_q.numpy())
    local, out_root = smooth_response(torch.from_numpy(b), torch.from_numpy(kn.quaternion_to_matrix(q.numpy())),
                                      base_root, root, keyframes)
    out = torch.from_numpy(kn.matrix_to_quaternion(local.numpy()))
    out[keyframes] = q[keyframes]
    return out, out_root
