"""What an animator sees of the bundled model: a big drag does not make the hand pop, with options.exact or without."""

import numpy as np
import pytest

from betweener.models.registry import DEFAULT_CHECKPOINT
from betweener.rig.inference import Inbetweener
from betweener.rig.session import Rig


def _jerk(p: np.ndarray) -> float:
    """Mean norm of the third differences of a trajectory (T, 3) over frames."""
    return float(np.linalg.norm(p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3], axis=-1).mean())


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no bundled model")
@pytest.mark.parametrize("offset", [(0, 0.25, 0), (0.25, 0, 0), (0, 0, 0.25)])
def test_a_25_cm_hand_drag_at_most_doubles_the_hands_jerk(offset):
    """Issue 16: the rig as the editor runs it (exact post-pass on): a hand dragged 25 cm at frame 12
    of a new 30-frame shot moves there smoothly; its mean jerk over the window stays within 2x what it
    was (1.30-1.54x since a lone correction spreads wider, exact.meet_constraints(apart=True);
    1.72-1.96x with the response smoothed before the post-pass, response.py; 4.2-6.6x before)."""
    model = Inbetweener.load(backend="torch")
    rig = Rig.new(model, frames=30)
    hand = model.skeleton.index("Hand_L")
    before = rig.regenerate().global_transforms()[1][:, hand]
    target = before[12] + np.asarray(offset)
    rig.set_constraint(12, "Hand_L", "position", target.tolist())
    after = rig.regenerate().global_transforms()[1][:, hand]
    assert np.linalg.norm(after[12] - target) < 1e-6                      # met, as the editor shows it
    assert _jerk(after) <= 2.0 * _jerk(before), f"jerk {_jerk(after) / _jerk(before):.2f}x the undragged hand's"


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no bundled model")
def test_without_exact_a_big_reach_spreads_wider_with_less_jerk(monkeypatch):
    """Without options.exact the post-pass meets the network's own reach for a hand dragged 25 cm,
    and spreads that correction wider than the radius (exact.SPREAD): less jerk on the hand than
    the same pass at the radius alone, the hand met at the same place either way."""
    from betweener.rig import inference

    model = Inbetweener.load(backend="torch")
    hand = model.skeleton.index("Hand_L")

    def dragged():  # a new shot, its hand dragged 25 cm at frame 12: the hand's path
        rig = Rig.new(model, frames=30)
        rig.exact = False
        target = rig.regenerate().global_transforms()[1][12, hand] + np.array([0.25, 0.0, 0.0])
        rig.set_constraint(12, "Hand_L", "position", target.tolist())
        return rig.regenerate().global_transforms()[1][:, hand]

    spread = dragged()
    monkeypatch.setattr(inference, "SPREAD", 1.0)
    narrow = dragged()
    # the same reach met. No check that it falls short of the target: the pose-context model's
    # network comes within exact.NEAR of this drag, so the pass then meets the target itself
    assert np.linalg.norm(spread[12] - narrow[12]) < 1e-6
    assert _jerk(spread) < 0.9 * _jerk(narrow), f"{_jerk(spread) / _jerk(narrow):.2f}x"


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no bundled model")
def test_without_exact_a_planted_foot_keeps_its_pin_against_moved_constraints(sample_cache, monkeypatch):
    """Without options.exact the post-pass meets the network's reach, but not a planted foot's
    (inference._unplanted): on sample windows with constraints moved off the motion (the OOD
    protocol) the feet slide less over the take's own contacts than when that reach is met too
    (0.89x with the bundled model and with training's step 24,000), and the other constraints
    are met as closely."""
    import torch

    from betweener.core.rotations import quaternion_to_matrix
    from betweener.data.cache import MotionCache
    from betweener.evaluation.evaluate import fixed_windows, product_motion
    from betweener.evaluation.metrics import foot_skating
    from betweener.evaluation.protocols import protocol, sample_eval_constraints
    from betweener.rig import inference

    cache = MotionCache(sample_cache, "train")
    model = Inbetweener.load(backend="torch")
    sk = model.skeleton
    (w,) = fixed_windows(cache, 80, seed=3, batch=80)
    masks, tp, tr = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations), protocol("ood"),
                                            torch.Generator().manual_seed(5))
    below_feet = [j for f in sk.feet for j in sk.subtree(f)]

    def returned():
        pos, _ = product_motion(model, w, masks, tp, tr)                                 # (B, T, J, 3)
        total, count = foot_skating(pos, w.contacts, list(sk.feet))
        return total / count, pos

    skating, pos = returned()
    monkeypatch.setattr(inference, "_unplanted", lambda r, planted, skeleton: r)
    skating_met, pos_met = returned()
    assert skating < 0.95 * skating_met, f"{skating / skating_met:.2f}x the sliding with the feet's reach met"
    others = masks.constrained().position.clone()
    others[..., below_feet] = False
    miss, miss_met = ((p - tp.double()).norm(dim=-1)[others].mean() for p in (pos, pos_met))
    assert miss < 1.02 * miss_met  # the other constraints met as closely
