"""Where the exact post-pass misses OOD constraints: frames with one position constraint against
frames where several (each moved independently by up to 28 cm) share a frame and may contradict
each other (a hand moved away from its own elbow, whose distance the forearm fixes), and the
least error any rigid skeleton can have: for each pair of position constraints in one frame,
their two errors sum to at least how far the targets' distance lies outside what the bones
between them allow (exactly one bone's length for a parent and its child, at most the path's
length otherwise).

    python benchmarks/exact_ood.py --data data/bn2 --split validation --windows 100
"""

import argparse
import itertools

import numpy as np
import torch

from betweener.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import PROTOCOL_SEEDS, fixed_windows, with_exact_constraints
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.models.registry import DEFAULT_CHECKPOINT, load_model
from betweener.models.skel_betweener import Inputs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--split", default="validation")
    p.add_argument("--windows", type=int, default=100)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    model, sk, _ = load_model(args.checkpoint)
    proto = protocol("ood")
    g = torch.Generator().manual_seed(args.seed * 100 + PROTOCOL_SEEDS.index("ood"))  # the eval's own draws
    single, shared, feasible = [], [], []
    bound, count = 0.0, 0
    for w in fixed_windows(MotionCache(args.data, args.split), args.windows, args.seed):
        true_rot = quaternion_to_matrix(w.rotations)
        masks, target_pos, target_rot = sample_eval_constraints(w.positions, true_rot, proto, g)
        target_q = torch.where(masks.rotation[..., None], matrix_to_quaternion(target_rot), w.rotations)
        with torch.no_grad():
            out = model(Inputs(target_pos, target_q, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks))
        pos, _ = with_exact_constraints(out, w, masks, target_pos, target_rot, sk.parents)
        c = masks.constrained().position                                              # (B, T, J)
        err = (pos - target_pos.double()).norm(dim=-1)[c]
        many = (c.sum(-1, keepdim=True).expand_as(c) > 1)[c]
        single += err[~many].tolist()
        shared += err[many].tolist()
        lengths = w.offsets.double().norm(dim=-1)                                     # (B, J) bone to the parent
        ok = torch.ones_like(c)
        for b, f in c.any(-1).nonzero().tolist():
            joints = c[b, f].nonzero()[:, 0].tolist()
            count += len(joints)
            for i, k in itertools.combinations(joints, 2):
                gap = _outside(float((target_pos[b, f, i] - target_pos[b, f, k]).norm()), i, k, sk.parents,
                               lengths[b])
                bound += gap
                if gap > 0:
                    ok[b, f] = False
        feasible += err[ok[c]].tolist()
    single, shared = np.array(single), np.array(shared)
    print(f"position constraints alone in their frame: {len(single)}, mean error {1000 * single.mean():.3f} mm, "
          f"max {1000 * single.max():.3f} mm")
    print(f"sharing a frame with another: {len(shared)}, mean error {1000 * shared.mean():.1f} mm, "
          f"max {1000 * shared.max():.1f} mm")
    print(f"in frames whose pairs all fit the bones: {len(feasible)}, mean error {1000 * np.mean(feasible):.3f} mm")
    print(f"all: mean {1000 * np.concatenate([single, shared]).mean():.2f} mm; "
          f"no rigid skeleton does better than {1000 * bound / count:.2f} mm")


def _outside(distance: float, i: int, k: int, parents, lengths) -> float:
    """How far (m) a distance between joints i and k lies outside what the bones between them allow."""
    def up(j):
        out = [j]
        while parents[out[-1]] >= 0:
            out.append(parents[out[-1]])
        return out
    a, b = up(i), up(k)
    common = next(j for j in a if j in b)
    bones = a[:a.index(common)] + b[:b.index(common)]                                # each bone named by its child
    reach = float(lengths[bones].sum())
    return abs(distance - reach) if len(bones) == 1 else max(0.0, distance - reach)


if __name__ == "__main__":
    main()
