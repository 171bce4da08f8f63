import math

import torch

from betweener.data.windows import yaw_matrix
from betweener.evaluation.metrics import MetricTotals, evaluate
from betweener.models.masks import keyframe_masks


def _motion(b=1, t=4, j=2):
    pos = torch.zeros(b, t, j, 3, dtype=torch.float64)
    rot = torch.eye(3, dtype=torch.float64).expand(b, t, j, 3, 3).clone()
    return pos, rot


def test_hand_computed_l2p_and_geor():
    true_pos, true_rot = _motion()
    pred_pos, pred_rot = true_pos.clone(), true_rot.clone()
    masks = keyframe_masks(1, 4, 2)            # frames 0 and 3 given
    pred_pos[0, 1, 0] = torch.tensor([3.0, 4.0, 0.0])   # error 5 on an unknown entry
    pred_pos[0, 0, 0] = torch.tensor([100.0, 0, 0])     # keyframe entries are not counted
    pred_rot[0, 2, 1] = yaw_matrix(torch.tensor(0.5, dtype=torch.float64))
    out = evaluate(pred_pos, pred_rot, true_pos, true_rot, masks)
    assert math.isclose(out["l2p"], 5.0 / 4)        # 4 unknown entries (frames 1, 2 x 2 joints)
    assert math.isclose(out["geor"], 0.5 / 4, abs_tol=1e-5)
    assert math.isnan(out["constraint_l2p"]) and math.isnan(out["constraint_geor"])


def test_constraint_metrics_use_targets_and_exclude_constrained_entries():
    true_pos, true_rot = _motion()
    masks = keyframe_masks(1, 4, 2)
    masks.position[0, 1, 0] = True
    masks.rotation[0, 2, 1] = True
    target = true_pos.clone()
    target[0, 1, 0] = torch.tensor([0.0, 0.2, 0.0])  # an OOD-moved constraint
    pred_pos = true_pos.clone()
    pred_pos[0, 1, 0] = torch.tensor([0.0, 0.1, 0.0])
    pred_pos[0, 2, 0] = torch.tensor([0.0, 0.0, 0.3])
    out = evaluate(pred_pos, true_rot, true_pos, true_rot, masks, target_positions=target)
    assert math.isclose(out["constraint_l2p"], 0.1, abs_tol=1e-6)  # against the moved value, not the truth
    assert math.isclose(out["l2p"], 0.3 / 3, abs_tol=1e-6)  # the constrained entry is excluded
    assert math.isclose(out["constraint_geor"], 0.0, abs_tol=1e-5)
    assert math.isclose(out["geor"], 0.0, abs_tol=1e-5)


def test_totals_pool_entries_across_batches():
    totals = MetricTotals()
    for err, t in ((1.0, 4), (4.0, 7)):
        true_pos, true_rot = _motion(t=t, j=1)
        pred = true_pos + torch.tensor([err, 0, 0], dtype=torch.float64)
        totals.add(pred, true_rot, true_pos, true_rot, keyframe_masks(1, t, 1))
    # 2 unknown entries at error 1 and 5 at error 4: pooled, not averaged per batch
    assert math.isclose(totals.result()["l2p"], (2 * 1 + 5 * 4) / 7)


def test_foot_skating_counts_horizontal_speed_while_planted():
    from betweener.evaluation.metrics import foot_skating

    pos = torch.zeros(1, 4, 3, 3, dtype=torch.float64)
    pos[0, :, 1, 0] = torch.tensor([0.0, 0.01, 0.03, 0.06])   # foot 1 slides 1, 2, 3 cm per frame ...
    pos[0, :, 1, 1] = torch.tensor([0.0, 0.5, 0.0, 0.5])      # ... and bobs up and down (not skating)
    pos[0, :, 2, 2] = 1.0                                     # foot 2 stays put
    contacts = torch.zeros(1, 4, 3)
    contacts[0, :3, 1] = 1.0                                  # planted on frames 0-2: steps 0-1 and 1-2
    contacts[0, :, 2] = 1.0
    total, count = foot_skating(pos, contacts, feet=(1, 2))
    assert count == 2 + 3 and math.isclose(total, 1.0 + 2.0, rel_tol=1e-6)


def test_npss_is_zero_for_equal_spectra_and_grows_with_jitter():
    from betweener.evaluation.metrics import continuous_quaternions, npss

    t = torch.linspace(0, 1, 32, dtype=torch.float64)
    smooth = torch.stack([torch.sin(2 * math.pi * t), torch.cos(2 * math.pi * t)], dim=-1)[None]  # (1, T, 2)
    s, w = npss(smooth, smooth)
    assert s / w < 1e-12
    jitter = smooth + 0.05 * torch.tensor([1.0, -1.0], dtype=torch.float64).repeat(16)[None, :, None]
    more = smooth + 0.2 * torch.tensor([1.0, -1.0], dtype=torch.float64).repeat(16)[None, :, None]
    a, wa = npss(jitter, smooth)
    b, wb = npss(more, smooth)
    assert 0 < a / wa < b / wb
    # a quaternion sign flip is no jump after continuous_quaternions
    q = torch.zeros(1, 3, 1, 4, dtype=torch.float64)
    q[..., 0] = 1.0
    q[0, 1] = -q[0, 1]
    assert torch.equal(continuous_quaternions(q), torch.abs(q))


def test_mean_jerk_by_hand():
    from betweener.evaluation.metrics import mean_jerk

    pos = torch.zeros(1, 5, 1, 3, dtype=torch.float64)
    pos[0, :, 0, 0] = torch.tensor([0.0, 0.0, 0.0, 0.01, 0.0], dtype=torch.float64)  # a 1 cm blip at frame 3
    total, count = mean_jerk(pos)
    # third differences: frames 0-3: 0.01 - 0 = 1 cm; frames 1-4: 0 - 3 * 0.01 = -3 cm
    assert count == 2 and math.isclose(total, 1.0 + 3.0, rel_tol=1e-9)
    ramp = torch.arange(6, dtype=torch.float64).view(1, 6, 1, 1).expand(1, 6, 1, 3) ** 2  # constant acceleration
    assert mean_jerk(ramp)[0] == 0.0
