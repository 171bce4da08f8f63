import math

import torch

from betweener.constraints import keyframe_masks
from betweener.metrics import MetricTotals, evaluate
from betweener.data import yaw_matrix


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
