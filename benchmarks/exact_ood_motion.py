"""How much of the exact post-pass's OOD foot skating and jerk any network could remove: the pass
run on the windows' own (true) motion, against the least foot skating any motion that meets the
keyframes and the OOD position constraints exactly must have.

The bound: within each span where the mocap's foot is planted (what foot skating measures), the
foot's horizontal path must pass, in frame order, the keyframes' feet and within reach of every
constrained joint of its leg (a joint constrains the foot to a disc of the bones' length between
them: 0 for the foot itself, the toe's bone for a toe, the shin for a knee, ...). The path between
two such discs is at least the distance between them, whatever the motion.

    python benchmarks/exact_ood_motion.py --split validation --windows 100 --seed 1
    python benchmarks/exact_ood_motion.py --split test --windows 1000 --seed 0

docs/model.md ("The exact pass's OOD skating: its own, not the network's") quotes this command.
"""

import argparse
import itertools
from types import SimpleNamespace

import numpy as np
import torch
from tqdm import tqdm

from betweener.core.footlock import contact_spans
from betweener.core.rotations import quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import PROTOCOL_SEEDS, fixed_windows, with_exact_constraints
from betweener.evaluation.metrics import foot_skating, mean_jerk
from betweener.evaluation.protocols import protocol, sample_eval_constraints


def least_skating(w, masks, target_pos, feet, parents) -> float:
    """Summed horizontal path (cm) the feet of any exact motion must slide while the mocap's are planted."""
    pos, off = w.positions.double().numpy(), w.offsets.double().numpy()            # (B, T, J, 3), (B, J, 3)
    target = target_pos.double().numpy()
    total = 0.0
    for b in range(pos.shape[0]):
        for f in feet:
            chain, j, reach = [], f, 0.0            # (joint, bones between it and the foot)
            while j >= 0:
                chain.append((j, reach))
                reach += float(np.linalg.norm(off[b, j]))
                j = parents[j]
            chain += [(k, float(np.linalg.norm(off[b, k]))) for k in range(len(parents)) if parents[k] == f]
            planted = (w.contacts[b, :, f] > 0.5).numpy()
            for first, last in contact_spans(planted):
                discs = []                                                          # (centre (x, z), radius)
                for k in range(first, last + 1):
                    if masks.keyframes[b, k]:
                        discs.append((pos[b, k, f, [0, 2]], 0.0))
                        continue
                    discs += [(target[b, k, j, [0, 2]], r) for j, r in chain if masks.position[b, k, j]]
                total += sum(100 * max(0.0, float(np.linalg.norm(c2 - c1)) - r1 - r2)
                             for (c1, r1), (c2, r2) in itertools.pairwise(discs))
    return total


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--split", default="validation")
    p.add_argument("--windows", type=int, default=100)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(1)
    cache = MotionCache(args.data, args.split)
    sk = cache.skeleton
    feet = list(sk.feet)
    g = torch.Generator().manual_seed(args.seed * 100 + PROTOCOL_SEEDS.index("ood"))  # the eval's own draws
    sums = dict.fromkeys(("truth_jerk", "jerk", "jerk_n", "truth_skate", "skate", "skate_n", "bound"), 0.0)
    for w in tqdm(fixed_windows(cache, args.windows, args.seed), desc="windows"):
        masks, target_pos, target_rot = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations),
                                                                protocol("ood"), g)
        truth = SimpleNamespace(local_rotations=quaternion_to_matrix(w.local_rotations).double(),
                                root_positions=w.root_positions.double(), contacts=w.contacts.double())
        pos, _ = with_exact_constraints(truth, w, masks, target_pos, target_rot, sk.parents)
        for key, (total, count) in (("jerk", mean_jerk(pos)), ("skate", foot_skating(pos, w.contacts, feet))):
            sums[key] += total
            sums[f"{key}_n"] += count
        sums["truth_jerk"] += mean_jerk(w.positions)[0]
        sums["truth_skate"] += foot_skating(w.positions, w.contacts, feet)[0]
        sums["bound"] += least_skating(w, masks, target_pos, feet, sk.parents)
    skate = sums["truth_skate"] / sums["skate_n"]
    print(f"{args.split}, {args.windows} windows, OOD: the motion's own foot skating {skate:.4f} cm/frame, "
          f"mean jerk {sums['truth_jerk'] / sums['jerk_n']:.4f} cm/frame^3")
    print(f"the exact pass on the true motion: mean jerk {sums['jerk'] / sums['truth_jerk']:.2f}x, "
          f"foot skating {sums['skate'] / sums['truth_skate']:.2f}x the motion's own")
    print(f"any motion meeting the constraints exactly: foot skating >= {sums['bound'] / sums['skate_n'] / skate:.2f}x")


if __name__ == "__main__":
    main()
