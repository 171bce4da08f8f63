"""Where SKEL-Betweener's keyframes-only (0%) motion error lies against TwoStage's: the network's own
output (no rig) on the eval's windows with no constraints, L2P per joint and per window length, and
the ratio of the two models' errors. A ratio alike on every joint points at the whole body's path, one
that grows with the window length at the network's temporal reach (8 layers of radius 2: 16 frames).

    python benchmarks/keyframes_only_gap.py [--windows 600] [--seed 11]

docs/results.md ("Session 20") quotes this command.
"""

import argparse

import torch
from tqdm import tqdm

from betweener.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import PROTOCOL_SEEDS, fixed_windows
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.models.registry import load_model
from betweener.models.skel_betweener import Inputs


def against_twostage(description: str):
    """The options both gap scripts take; returns them, the split's cache and the two networks."""
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="models/skel-betweener-bn2.pt")
    p.add_argument("--twostage", default="models/twostage-bn2.pt")
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--split", default="validation")
    p.add_argument("--windows", type=int, default=600)
    p.add_argument("--seed", type=int, default=11)
    args = p.parse_args()
    torch.set_num_threads(1)
    models = {"skel-betweener": load_model(args.checkpoint)[0].eval(), "twostage": load_model(args.twostage)[0].eval()}
    return args, MotionCache(args.data, args.split), models


def main() -> None:
    args, cache, models = against_twostage(__doc__)
    sk = cache.skeleton
    g = torch.Generator().manual_seed(args.seed * 100 + PROTOCOL_SEEDS.index("ratio-0"))   # the eval's own draws
    by_joint = {m: torch.zeros(sk.num_joints, dtype=torch.float64) for m in models}
    by_length: dict[int, dict[str, float]] = {}
    count = 0
    for w in tqdm(fixed_windows(cache, args.windows, args.seed), desc="windows"):
        masks, tp, tr = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations), protocol("ratio-0"), g)
        tq = torch.where(masks.rotation[..., None], matrix_to_quaternion(tr), w.rotations)
        inputs = Inputs(tp, tq, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks)
        count += w.shape[0] * (w.shape[1] - 2)
        for m, model in models.items():
            with torch.no_grad():
                out = model(inputs)
            err = (out.fk_positions.double() - w.positions.double()).norm(dim=-1)[:, 1:-1]   # (B, T-2, J) interior
            by_joint[m] += err.sum((0, 1))
            length = by_length.setdefault(w.shape[1], {})
            length[m] = length.get(m, 0.0) + float(err.mean(-1).sum())
            length[f"{m} n"] = length.get(f"{m} n", 0) + err.shape[0] * err.shape[1]
    print(f"{args.split}, {args.windows} windows, keyframes only: L2P (cm) per joint, SKEL-Betweener / TwoStage")
    for j, name in enumerate(sk.joints):
        a, b = (100 * float(by_joint[m][j]) / count for m in models)
        print(f"  {name:12s} {a:5.2f} / {b:5.2f}  ({a / b:.2f}x)")
    print("per window length (frames): L2P (cm), SKEL-Betweener / TwoStage")
    for frames in sorted(by_length):
        a, b = (100 * by_length[frames][m] / by_length[frames][f"{m} n"] for m in models)
        print(f"  {frames:3d}  {a:5.2f} / {b:5.2f}  ({a / b:.2f}x)")


if __name__ == "__main__":
    main()
