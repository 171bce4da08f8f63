"""How the corrections' smoother (ModelConfig.smooth_output) changes a trained
model's motion, before any training with it: motion L2P, constraint L2P, mean
jerk and foot skating (as ratios to the truth's own) on fixed validation
windows, in-distribution protocol (5% constraints).

    python benchmarks/smoother_strength.py --checkpoint models/skel-betweener-bn2.pt \\
        --strength 0 1 4 16 [--windows 500]
"""

from __future__ import annotations

import argparse

import torch

from betweener.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import fixed_windows
from betweener.evaluation.metrics import MetricTotals, foot_skating, mean_jerk
from betweener.evaluation.protocols import PROTOCOLS, sample_eval_constraints
from betweener.models.registry import architecture, load_checkpoint
from betweener.models.skel_betweener import Inputs, SkelBetweener


@torch.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default="models/skel-betweener-bn2.pt")
    parser.add_argument("--cache", default="data/bn2")
    parser.add_argument("--strength", type=float, nargs="+", default=[0.0, 1.0, 4.0, 16.0])
    parser.add_argument("--windows", type=int, default=500)
    args = parser.parse_args()
    state = load_checkpoint(args.checkpoint)
    cache = MotionCache(args.cache, "validation")
    sk = cache.skeleton
    batches = fixed_windows(cache, args.windows, seed=1)
    truth_jerk = sum(mean_jerk(w.positions)[0] for w in batches) / sum(mean_jerk(w.positions)[1] for w in batches)
    skate = [foot_skating(w.positions, w.contacts, sk.feet) for w in batches]
    truth_skate = sum(s for s, _ in skate) / sum(c for _, c in skate)
    for strength in args.strength:
        cfg = architecture("skel-betweener").config({**state["model_config"], "smooth_output": strength}, checkpoint=True)
        model = SkelBetweener(cfg, sk.parents, sk.feet).eval()
        model.load_state_dict(state["model"])
        totals, g = MetricTotals(), torch.Generator().manual_seed(0)
        for w in batches:
            true_rot = quaternion_to_matrix(w.rotations)
            masks, pos, rot = sample_eval_constraints(w.positions, true_rot, PROTOCOLS["in-distribution"], g)
            q = torch.where(masks.rotation[..., None], matrix_to_quaternion(rot), w.rotations)
            out = model(Inputs(pos, q, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks))
            totals.add(out.fk_positions, out.fk_rotations, w.positions, true_rot, masks, pos, rot,
                       true_contacts=w.contacts, feet=sk.feet)
        r = totals.result()
        print(f"strength {strength:5.1f}: L2P {r['l2p']:.4f} m, constraint L2P {100 * r['constraint_l2p']:.2f} cm, "
              f"jerk {r['jerk'] / truth_jerk:.2f}x the truth's, foot skating {r['foot_skating'] / truth_skate:.2f}x")


if __name__ == "__main__":
    main()
