"""The network's response to sparse constraints, smoothed before the exact post-pass (response.py)."""

import numpy as np
import torch

from betweener.core.response import SIGMA, smooth_response, smooth_response_quaternions
from betweener.core.rotations import axis_angle_to_matrix, matrix_to_axis_angle, quaternion_to_matrix, random_quaternion

T, J = 24, 3


def _base(seed=0):
    g = torch.Generator().manual_seed(seed)
    local = quaternion_to_matrix(random_quaternion((T, J), generator=g).double())
    root = torch.randn(T, 3, generator=g, dtype=torch.float64)
    key = torch.zeros(T, dtype=torch.bool)
    key[[0, T - 1]] = True
    return local, root, key


def test_no_response_leaves_the_keyframes_only_motion_bit_for_bit():
    local, root, key = _base()
    out, out_root = smooth_response(local, local.clone(), root, root.clone(), key)
    assert torch.equal(out, local) and torch.equal(out_root, root)


def test_a_one_frame_response_is_spread_as_a_gaussian_and_keyframes_stay():
    local, root, key = _base(1)
    f, turn = 10, torch.tensor([0.0, 0.3, 0.0], dtype=torch.float64)
    popped = local.clone()
    popped[f, 1] = local[f, 1] @ axis_angle_to_matrix(turn)                 # the network's pop at frame f
    pushed = root.clone()
    pushed[f] += torch.tensor([0.1, 0.0, 0.0], dtype=torch.float64)
    out, out_root = smooth_response(local, popped, root, pushed, key)
    got = matrix_to_axis_angle(local[:, 1].transpose(-1, -2) @ out[:, 1])[:, 1].numpy()   # (T,) the turn kept
    k = np.arange(T) - f
    want = 0.3 * np.exp(-0.5 * (k / SIGMA) ** 2) / np.exp(-0.5 * (np.arange(-6, 7) / SIGMA) ** 2).sum()
    want[np.abs(k) > 3 * SIGMA] = 0.0
    np.testing.assert_allclose(got, want, atol=1e-12)
    np.testing.assert_allclose((out_root - root)[:, 0].numpy(), want / 3.0, atol=1e-12)
    assert abs(got.sum() - 0.3) < 1e-9                                       # the whole response, spread
    assert torch.equal(out[:, [0, 2]], local[:, [0, 2]])                     # joints without a response
    assert torch.equal(out[key], local[key]) and torch.equal(out_root[key], root[key])


def test_the_quaternion_form_keeps_the_keyframes_bits():
    local, root, key = _base(2)
    g = torch.Generator().manual_seed(3)
    q_base = random_quaternion((T, J), generator=g).double()
    q = random_quaternion((T, J), generator=g).double()
    q[key] = q_base[key] * -1.0                                              # the same rotation, other sign
    out, out_root = smooth_response_quaternions(q_base, q, root, root + 0.01, key)
    assert torch.equal(out[key], q[key]) and torch.equal(out_root[key], root[key])
    assert out.shape == q.shape and torch.allclose(out.norm(dim=-1), torch.ones(T, J, dtype=torch.float64))
