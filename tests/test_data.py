
import pytest
import torch

from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import (
    matrix_geodesic_distance,
    matrix_to_quaternion,
    quaternion_geodesic_distance,
    quaternion_to_matrix,
)
from betweener.data.cache import MotionCache, WindowSampler
from betweener.data.windows import Windows, mirror_windows, yaw_matrix
from betweener.models.features import FEATURES, features, initial_guess, interpolate_positions, interpolate_rotations
from betweener.models.masks import keyframe_masks, sample_training_masks


@pytest.fixture(scope="module")
def cache(sample_cache):
    return MotionCache(sample_cache, "train")


def test_windows_are_canonical_and_consistent(cache):
    sampler = WindowSampler(cache, batch_size=16, seed=1)
    for _ in range(5):
        w = sampler.sample()
        b, t, j = w.shape
        assert 10 <= t <= 30 and b == 16 and j == 21
        # root over the origin of the ground plane at the first frame, height kept
        torch.testing.assert_close(w.root_positions[:, 0, [0, 2]], torch.zeros(b, 2), atol=1e-5, rtol=0)
        assert (w.root_positions[:, 0, 1] > 0.5).all()
        # facing +Z: the left hip is on +X
        hip_l, hip_r = cache.skeleton.index("UpperLeg_L"), cache.skeleton.index("UpperLeg_R")
        across = w.positions[:, 0, hip_l] - w.positions[:, 0, hip_r]
        assert (across[:, 0] > 0).all()
        torch.testing.assert_close(across[:, 2], torch.zeros(b), atol=1e-5, rtol=0)
        # global quantities are the forward kinematics of the local ones
        grot, gpos = forward_kinematics(w.local_rotation_matrices(), w.root_positions, w.offsets[:, None],
                                        cache.skeleton.parents)
        torch.testing.assert_close(gpos, w.positions, atol=1e-5, rtol=0)
        torch.testing.assert_close(grot, w.rotation_matrices(), atol=1e-5, rtol=0)


def test_sampler_is_reproducible_and_resumable(cache):
    a, b = WindowSampler(cache, batch_size=4, seed=7), WindowSampler(cache, batch_size=4, seed=7)
    a.sample()
    state = a.state_dict()
    first = a.sample()
    b.load_state_dict(state)
    torch.testing.assert_close(b.sample().positions, first.positions)


def test_windows_at_known_start_match_the_take(cache):
    start = int(cache.take_starts[0])
    w = cache.windows(torch.tensor([start]), 12)
    torch.testing.assert_close(w.local_rotations[0, :, 1:], cache.local_rotations[start:start + 12, 1:])  # only the root turns


def test_mirroring(cache):
    sampler = WindowSampler(cache, batch_size=8, seed=3, mirror=True)
    sk = cache.skeleton
    idx = cache.take_starts[:1, None] + torch.arange(20)  # (1, 20)
    w = Windows(cache.local_rotations[idx], cache.root_positions[idx], cache.positions[idx],
                cache.rotations[idx], cache.contacts[idx], cache.take_offsets[:1])
    m = mirror_windows(w, sk, sampler.reflections)
    # twice is the identity
    back = mirror_windows(m, sk, sampler.reflections)
    torch.testing.assert_close(back.rotation_matrices(), w.rotation_matrices(), atol=1e-5, rtol=0)
    torch.testing.assert_close(back.local_rotation_matrices(), w.local_rotation_matrices(), atol=1e-5, rtol=0)
    torch.testing.assert_close(back.positions, w.positions)
    # positions are the reflected positions of the mirror joints, and forward
    # kinematics of the mirrored rotations lands on them (to the skeleton's own
    # asymmetry: its right shin is offset 0.4 mm from the mirrored left one)
    flip = torch.tensor([-1.0, 1.0, 1.0])
    torch.testing.assert_close(m.positions, w.positions[..., list(sk.mirror), :] * flip)
    grot, gpos = forward_kinematics(m.local_rotation_matrices(), m.root_positions, m.offsets[:, None], sk.parents)
    torch.testing.assert_close(gpos, m.positions, atol=1e-3, rtol=0)
    torch.testing.assert_close(grot, m.rotation_matrices(), atol=1e-5, rtol=0)
    torch.testing.assert_close(m.contacts, w.contacts[..., list(sk.mirror)])
    # mirrored local rotations stay close to what the real joints do (same rest frames)
    assert float(matrix_geodesic_distance(m.local_rotation_matrices(), w.local_rotation_matrices()).mean()) < 0.3
    assert sampler.sample().shape[0] == 8


def test_features_layout():
    pos = torch.randn(2, 5, 3, 3)
    rot = torch.tensor([1.0, 0, 0, 0]).expand(2, 5, 3, 4)
    con = torch.rand(2, 5, 3)
    f = features(pos, rot, con)
    assert f.shape == (2, 5, 3, FEATURES)
    torch.testing.assert_close(f[..., :3], pos)
    torch.testing.assert_close(f[..., 3:9], torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(2, 5, 3, 6))
    torch.testing.assert_close(f[..., 9], con)


def test_interpolation_by_hand():
    # one joint, 5 frames, known at frames 0, 1 and 4
    values = torch.tensor([0.0, 1.0, 99.0, 99.0, 4.0]).view(1, 5, 1, 1)
    mask = torch.tensor([True, True, False, False, True]).view(1, 5, 1)
    out = interpolate_positions(values, mask)
    torch.testing.assert_close(out.flatten(), torch.tensor([0.0, 1.0, 2.0, 3.0, 4.0]))
    # orientations: a half turn about Y split into equal steps
    angles = torch.tensor([0.0, 0.0, 0.0, 0.0, 3.0])
    rot = matrix_to_quaternion(yaw_matrix(angles)).view(1, 5, 1, 4)
    mask = torch.tensor([True, False, False, False, True]).view(1, 5, 1)
    got = quaternion_to_matrix(interpolate_rotations(rot, mask))
    expect = yaw_matrix(torch.tensor([0.0, 0.75, 1.5, 2.25, 3.0])).view(1, 5, 1, 3, 3)
    torch.testing.assert_close(got, expect, atol=1e-5, rtol=0)


def test_initial_guess_keeps_known_values(cache):
    w = WindowSampler(cache, batch_size=6, seed=5).sample()
    b, t, j = w.shape
    masks = sample_training_masks(b, t, j, cache.skeleton.feet, p_max=0.3, generator=torch.Generator().manual_seed(0))
    pos, rot, con = initial_guess(w.positions, w.rotations, w.contacts, masks, cache.skeleton.feet)
    torch.testing.assert_close(pos[masks.position], w.positions[masks.position])
    assert float(quaternion_geodesic_distance(rot[masks.rotation], w.rotations[masks.rotation]).max()) < 1e-4
    feet = list(cache.skeleton.feet)
    unknown_foot = ~masks.contact[..., feet]
    assert (con[..., feet][unknown_foot] == 0.5).all()
    torch.testing.assert_close(con[..., feet][~unknown_foot], w.contacts[..., feet][~unknown_foot])
    others = [i for i in range(j) if i not in feet]
    assert (con[..., others] == 0).all()
    # with keyframes only, an interior frame is the blend of the two ends
    only = keyframe_masks(b, t, j)
    pos, _, _ = initial_guess(w.positions, w.rotations, w.contacts, only, cache.skeleton.feet)
    k = t // 2
    expect = w.positions[:, 0] + (w.positions[:, -1] - w.positions[:, 0]) * (k / (t - 1))
    torch.testing.assert_close(pos[:, k], expect, atol=1e-5, rtol=0)


def test_neutral_pose_is_an_upright_pose_over_the_origin(cache):
    from betweener.data.cache import neutral_pose

    rotations, root = neutral_pose(cache, windows=512)
    sk = cache.skeleton
    assert rotations.shape == (sk.num_joints, 4) and root.shape == (3,)
    assert torch.allclose(rotations.norm(dim=-1), torch.ones(sk.num_joints, dtype=torch.float64))
    assert root[0] == 0 and root[2] == 0 and root[1] > 0.5
    _, pos = forward_kinematics(quaternion_to_matrix(rotations), root, torch.from_numpy(sk.offsets).double(),
                                sk.parents)
    head, feet = pos[sk.index("Head"), 1], pos[list(sk.feet), 1]
    assert float(head) > float(root[1]) > float(feet.max())  # standing, not the BVH rest pose
    assert float(feet.min()) > -0.05
