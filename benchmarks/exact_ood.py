"""Where the exact post-pass misses OOD constraints: frames with one position constraint against
frames where several (each moved independently by up to 28 cm) share a frame and may contradict
each other (a hand moved away from its own shoulder beyond the arm's length).

    python benchmarks/exact_ood.py --data data/bn2 --split validation --windows 100
"""

import argparse

import numpy as np
import torch

from betweener.constraints import protocol, sample_eval_constraints
from betweener.data import MotionCache
from betweener.evaluate import PROTOCOL_SEEDS, fixed_windows, with_exact_constraints
from betweener.inference import DEFAULT_CHECKPOINT
from betweener.model import Inputs
from betweener.rotations import matrix_to_quaternion, quaternion_to_matrix
from betweener.train import load_model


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
    single, shared = [], []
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
    single, shared = np.array(single), np.array(shared)
    print(f"position constraints alone in their frame: {len(single)}, mean error {1000 * single.mean():.3f} mm, "
          f"max {1000 * single.max():.3f} mm")
    print(f"sharing a frame with another: {len(shared)}, mean error {1000 * shared.mean():.1f} mm, "
          f"max {1000 * shared.max():.1f} mm")
    print(f"all: mean {1000 * np.concatenate([single, shared]).mean():.2f} mm")


if __name__ == "__main__":
    main()
