"""Planted feet: contact spans, pins, two-bone IK (footlock.py)."""

import torch

from betweener.core.footlock import contact_spans, lock_feet, two_bone_ik, without_pinned
from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import axis_angle_to_matrix, quaternion_to_matrix, random_quaternion
from betweener.models.masks import keyframe_masks

# Hips, UpperLeg_L, LowerLeg_L, Foot_L, Toes_L, Spine
PARENTS = [-1, 0, 1, 2, 3, 0]
OFFSETS = torch.tensor([[0, 0, 0], [0.1, -0.05, 0], [0, -0.42, 0], [0, -0.41, 0], [0, -0.05, 0.12],
                        [0, 0.2, 0]], dtype=torch.float64)
FOOT = 3


def _walk(frames: int = 24) -> tuple[torch.Tensor, torch.Tensor]:
    """Local rotations (1, T, 6, 3, 3) and root (1, T, 3): a bent leg swinging a little as the root drifts."""
    g = torch.Generator().manual_seed(0)
    t = torch.arange(frames, dtype=torch.float64)
    local = torch.eye(3, dtype=torch.float64).repeat(1, frames, 6, 1, 1)
    local[0, :, 1] = axis_angle_to_matrix(torch.stack([0.2 * torch.sin(t / 4), 0 * t, 0 * t], -1))
    local[0, :, 2] = axis_angle_to_matrix(torch.stack([0.6 + 0.1 * torch.cos(t / 3), 0 * t, 0 * t], -1))
    local[0, :, 3] = axis_angle_to_matrix(torch.stack([-0.2 + 0 * t, 0.05 * torch.sin(t / 2), 0 * t], -1))
    local[0, :, 5] = quaternion_to_matrix(random_quaternion((frames,), generator=g).double())
    root = torch.stack([0.003 * t, 0.85 + 0.005 * torch.sin(t), 0.004 * t], -1)[None]
    return local, root


def test_contact_spans():
    assert contact_spans(torch.tensor([0, 1, 1, 0, 1, 0, 1, 1, 1], dtype=torch.bool)) == [(1, 2), (4, 4), (6, 8)]
    assert contact_spans(torch.zeros(4, dtype=torch.bool)) == []


def test_two_bone_ik_reaches_every_target_in_reach_and_the_nearest_point_beyond():
    g = torch.Generator().manual_seed(1)
    n = 300
    hip_rot = quaternion_to_matrix(random_quaternion((n,), generator=g).double())
    knee_rot = quaternion_to_matrix(random_quaternion((n,), generator=g).double())
    thigh, shin = torch.tensor([0, -0.4, 0.0], dtype=torch.float64), torch.tensor([0, -0.42, 0.0], dtype=torch.float64)
    hip = torch.randn(n, 3, generator=g, dtype=torch.float64)
    knee = hip + hip_rot @ thigh
    ankle = knee + knee_rot @ shin
    direction = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)
    reach = 0.05 + 1.0 * torch.rand(n, generator=g, dtype=torch.float64)          # some beyond 0.82 m
    target = hip + direction * reach[:, None]
    new_hip, new_knee = (torch.from_numpy(m) for m in two_bone_ik(*(x.numpy() for x in (hip_rot, knee_rot, hip, knee,
                                                                                      ankle, target))))
    got = hip + new_hip @ thigh + new_knee @ shin
    inside = reach < 0.81
    assert (got - target).norm(dim=-1)[inside].max() < 1e-9
    # beyond reach: the leg straight towards the target
    far = reach > 0.83
    assert ((got - hip)[far] / (got - hip)[far].norm(dim=-1, keepdim=True) - direction[far]).norm(dim=-1).max() < 1e-6
    for m in (new_hip, new_knee):  # still rotations
        assert torch.allclose(m @ m.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand_as(m), atol=1e-12)


def test_a_planted_span_holds_its_foot_still_and_leaves_the_rest_alone():
    local, root = _walk()
    t = local.shape[1]
    contacts = torch.zeros(1, t, 6, dtype=torch.float64)
    contacts[0, 5:15, FOOT] = 0.9
    masks = keyframe_masks(1, t, 6, keyframes=(0, t - 1))
    masks.contact[:] = False
    masks.contact[:, [0, t - 1]] = True
    out, lowered = lock_feet(local, root, OFFSETS[None], PARENTS, [FOOT], contacts, masks)
    assert torch.equal(lowered, root)                                      # all in reach: the root stays
    before_rot, before = forward_kinematics(local, root, OFFSETS[None, None], PARENTS)
    after_rot, after = forward_kinematics(out, root, OFFSETS[None, None], PARENTS)
    hip = before[0, :, 1]
    assert torch.equal(after[0, :, 1], hip)
    # the network's own contact: the leg turns at the hip towards the span's one pin, the knee's
    # bend (the ankle's distance from the hip) as it was
    torch.testing.assert_close((after[0, :, FOOT] - hip).norm(dim=-1), (before[0, :, FOOT] - hip).norm(dim=-1),
                               rtol=0, atol=1e-12)
    pin = before[0, 5:15, FOOT].mean(0)  # the span's pin: where the network had the foot, on average
    ray = torch.nn.functional.normalize(after[0, 5:15, FOOT] - hip[5:15], dim=-1)
    towards = torch.nn.functional.normalize(pin - hip[5:15], dim=-1)
    assert (ray - towards).norm(dim=-1).max() < 1e-9                        # every frame's leg points at it
    slid = (before[0, 5:15, FOOT] - before[0, 5, FOOT])[:, [0, 2]].norm(dim=-1).max()
    assert slid > 0.01                                                      # where it slid before
    assert (after[0, 5:15, FOOT] - after[0, 5, FOOT])[:, [0, 2]].norm(dim=-1).max() < 0.25 * slid
    assert torch.equal(out[:, :, [0, 5]], local[:, :, [0, 5]])             # root and spine untouched
    assert torch.allclose(after_rot[0, :, FOOT], before_rot[0, :, FOOT], atol=1e-12)  # the foot keeps its turn
    assert torch.equal(out[0, :2], local[0, :2])                            # far from the span (blend 3): as it was
    assert torch.equal(out[0, t - 1], local[0, t - 1])


def test_a_mark_is_a_hard_pin_and_a_position_constraint_sets_the_pin():
    local, root = _walk()
    t = local.shape[1]
    contacts = torch.zeros(1, t, 6, dtype=torch.float64)                    # the network sees no contact
    masks = keyframe_masks(1, t, 6, keyframes=(0, t - 1))
    masks.contact[0, 8:13, FOOT] = True                                    # the user's marks
    contacts[0, 8:13, FOOT] = 1.0
    _, before = forward_kinematics(local, root, OFFSETS[None, None], PARENTS)
    target = before[0, 10, FOOT] + torch.tensor([0.03, 0.0, 0.02], dtype=torch.float64)
    positions = torch.zeros(1, t, 6, 3, dtype=torch.float64)
    positions[0, 10, FOOT] = target
    masks.position[0, 10, FOOT] = True
    out, lowered = lock_feet(local, root, OFFSETS[None], PARENTS, [FOOT], contacts, masks, positions)
    _, after = forward_kinematics(out, lowered, OFFSETS[None, None], PARENTS)
    assert (after[0, 8:13, FOOT] - target).norm(dim=-1).max() < 1e-9


def test_a_marked_pin_out_of_reach_lowers_the_root_smoothly_just_enough():
    local, root = _walk()
    t = local.shape[1]
    root[0, :, 2] = 0.025 * torch.arange(t, dtype=torch.float64)           # 2.5 cm/frame: the leg cannot keep up
    contacts = torch.zeros(1, t, 6, dtype=torch.float64)
    contacts[0, 6:16, FOOT] = 1.0
    masks = keyframe_masks(1, t, 6, keyframes=(0, t - 1))
    masks.contact[:] = False
    _, unmarked = lock_feet(local, root, OFFSETS[None], PARENTS, [FOOT], contacts, masks)
    assert torch.equal(unmarked, root)                                      # the network's own contact: no drop
    masks.contact[0, 6:16, FOOT] = True                                    # the user's marks
    out, lowered = lock_feet(local, root, OFFSETS[None], PARENTS, [FOOT], contacts, masks)
    _, after = forward_kinematics(out, lowered, OFFSETS[None, None], PARENTS)
    foot = after[0, 6:16, FOOT]
    assert (foot - foot[0]).norm(dim=-1).max() < 1e-6
    drop = root[0, :, 1] - lowered[0, :, 1]
    assert drop.min() >= 0 and 0 < drop.max() <= 0.15 and drop[0] == 0 and drop[-1] == 0
    assert torch.equal(lowered[..., [0, 2]], root[..., [0, 2]])             # only down
    assert (drop[2:] - 2 * drop[1:-1] + drop[:-2]).abs().max() < 0.5 * drop.max()  # no step in it


def test_without_pinned_drops_a_planted_foot_and_what_is_below_it_only():
    """The returned motion's reach is not met where a pin holds (inference.Inbetweener.run): a foot
    on its planted frames and the joints below it; its knee, the other foot and any unplanted frame
    keep their entries."""
    parents = (-1, 0, 1, 2, 3, 0, 5, 6, 7)     # root; leg 1-2-3 (foot), 4 (toe); leg 5-6-7 (foot), 8
    feet = (3, 7)
    position = torch.ones(2, 4, 9, dtype=torch.bool)                              # (B, T, J)
    planted = torch.zeros(2, 4, 9, dtype=torch.bool)
    planted[0, 1:3, 3] = True
    out = without_pinned(position, planted, feet, parents)
    dropped = torch.zeros_like(position)
    dropped[0, 1:3, 3:5] = True
    assert torch.equal(out, position & ~dropped)
    assert torch.equal(position, torch.ones_like(position))                     # the input is left alone


def test_a_span_holding_two_keyframes_far_apart_steps_between_them_instead_of_jumping_into_the_last():
    # the network calls the foot planted throughout while the body walks 46 cm: the keyframes' feet
    # lie far apart, so the foot must step between them somewhere
    local, root = _walk()
    t = local.shape[1]
    root[0, :, 0] = 0.02 * torch.arange(t, dtype=torch.float64)
    contacts = torch.full((1, t, 6), 0.9, dtype=torch.float64)
    masks = keyframe_masks(1, t, 6, keyframes=(0, t - 1))
    out, lowered = lock_feet(local, root, OFFSETS[None], PARENTS, [FOOT], contacts, masks)
    _, before = forward_kinematics(local, root, OFFSETS[None, None], PARENTS)
    _, after = forward_kinematics(out, lowered, OFFSETS[None, None], PARENTS)
    foot, own = after[0, :, FOOT], before[0, :, FOOT]
    assert torch.equal(foot[[0, -1]], own[[0, -1]])                          # the keyframes as given
    steps, own_steps = (foot[1:] - foot[:-1]).norm(dim=-1), (own[1:] - own[:-1]).norm(dim=-1)
    # pinned to the first keyframe's foot throughout, it jumped 45 cm into the last one (11x the network's step)
    assert steps.max() < 2.5 * own_steps.max()
    # and it is planted near each keyframe: nearer the keyframe's foot than the network had it
    early, late = slice(1, 4), slice(t - 4, t - 1)
    assert ((foot[early] - own[0]).norm(dim=-1) < 0.5 * (own[early] - own[0]).norm(dim=-1)).all()
    assert ((foot[late] - own[-1]).norm(dim=-1) < 0.5 * (own[late] - own[-1]).norm(dim=-1)).all()


def test_between_two_spans_nearer_than_their_blends_the_foot_steps_from_one_pin_to_the_other():
    local, root = _walk()
    t = local.shape[1]
    root[0, :, 0] = 0.02 * torch.arange(t, dtype=torch.float64)
    contacts = torch.zeros(1, t, 6, dtype=torch.float64)
    contacts[0, 2:7, FOOT] = contacts[0, 10:21, FOOT] = 0.9                 # three frames apart
    masks = keyframe_masks(1, t, 6, keyframes=(0, t - 1))
    out, lowered = lock_feet(local, root, OFFSETS[None], PARENTS, [FOOT], contacts, masks)
    _, before = forward_kinematics(local, root, OFFSETS[None, None], PARENTS)
    _, after = forward_kinematics(out, lowered, OFFSETS[None, None], PARENTS)
    foot, own = after[0, :, FOOT], before[0, :, FOOT]
    steps, own_steps = (foot[1:] - foot[:-1]).norm(dim=-1), (own[1:] - own[:-1]).norm(dim=-1)
    # where their blends met, the nearer pin held: the foot jumped from one to the other in one
    # frame (25 cm, 6.3x the network's largest step); now it takes four (11 cm at most)
    assert steps[6:10].max() < 3 * own_steps.max()
    for span in (slice(2, 5), slice(12, 19)):                              # still held inside each span
        assert (foot[span] - foot[span].mean(0)).norm(dim=-1).max() < 0.25 * (own[span] - own[span].mean(0)).norm(dim=-1).max()
