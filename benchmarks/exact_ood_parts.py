"""Where the exact post-pass's OOD foot skating and jerk come from, on the eval's own windows.

Foot skating (what the metric sums: horizontal foot speed while the mocap's foot is planted) is
split by what the plant's leg carries: a position constraint on the foot or a toe, on the knee or
the hip, a rotation constraint on the leg, one on the root, constraints on other joints only, or
none. Mean jerk is split into the frames within 3 of a constrained frame and the rest, and by
joint. Both as x the windows' own totals, for the model's "+ exact" row as `betweener eval` makes it.

    python benchmarks/exact_ood_parts.py --windows 500 --seed 11
    python benchmarks/exact_ood_parts.py --checkpoint runs/cpu15/steps/step_33750.pt

docs/model.md ("Kept (session 19)") quotes this command.
"""

import argparse
from collections import defaultdict

import torch
from tqdm import tqdm

from betweener.core.footlock import contact_spans
from betweener.core.rotations import quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import PROTOCOL_SEEDS, _predictions, fixed_windows
from betweener.evaluation.metrics import foot_skating, jerk_norms, mean_jerk
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.rig.inference import Inbetweener

NEAR_FRAMES = 3


def plant_class(position, rotation, leg: dict) -> str:
    """What a plant's frames (position, rotation: (F, J) bool) carry, most telling first."""
    if position[:, leg["tips"]].any():
        return "foot or toe position"
    if position[:, leg["upper"]].any():
        return "knee or hip position"
    if rotation[:, leg["all"]].any():
        return "leg rotation"
    if position[:, 0].any() or rotation[:, 0].any():
        return "root"
    return "other joints" if (position | rotation).any() else "nothing"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--split", default="validation")
    p.add_argument("--windows", type=int, default=500)
    p.add_argument("--seed", type=int, default=11)
    args = p.parse_args()
    torch.set_num_threads(1)
    rig = Inbetweener.load(args.checkpoint, backend="torch")
    cache = MotionCache(args.data, args.split)
    sk = cache.skeleton
    children = [[k for k in range(sk.num_joints) if sk.parents[k] == j] for j in range(sk.num_joints)]
    legs = {}
    for f in sk.feet:
        knee = sk.parents[f]
        legs[f] = {"tips": [f, *children[f]], "upper": [knee, sk.parents[knee]],
                   "all": [sk.parents[knee], knee, f, *children[f]]}
    g = torch.Generator().manual_seed(args.seed * 100 + PROTOCOL_SEEDS.index("ood"))   # the eval's own draws
    skating, spans = defaultdict(float), defaultdict(int)
    truth_skating = truth_jerk = near = far = 0.0
    by_joint = torch.zeros(sk.num_joints, dtype=torch.float64)
    for w in tqdm(fixed_windows(cache, args.windows, args.seed), desc="windows"):
        masks, tp, tr = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations), protocol("ood"), g)
        pos, _ = _predictions({"m": rig.model}, {"m": rig}, sk, w, masks, tp, tr, True)["m + exact"]
        sparse = masks.constrained()
        for b in range(pos.shape[0]):
            for f in sk.feet:
                for first, last in contact_spans((w.contacts[b, :, f] > 0.5).numpy()):
                    if last <= first:
                        continue
                    step = pos[b, first + 1:last + 1, f, [0, 2]] - pos[b, first:last, f, [0, 2]]
                    c = plant_class(sparse.position[b, first:last + 1], sparse.rotation[b, first:last + 1], legs[f])
                    skating[c] += 100 * float(step.double().norm(dim=-1).sum())
                    spans[c] += 1
        truth_skating += foot_skating(w.positions, w.contacts, sk.feet)[0]
        jerk = jerk_norms(pos)                                                                 # (B, T-3, J)
        truth_jerk += mean_jerk(w.positions)[0]
        constrained = (sparse.position | sparse.rotation).any(-1).double()[:, None]           # (B, 1, T)
        close = torch.nn.functional.max_pool1d(constrained, 2 * NEAR_FRAMES + 1, 1, NEAR_FRAMES)[:, 0] > 0
        close = close[:, 1:-2]                                   # (B, T-3) the frame at the stencil's middle
        near += float(jerk.sum(-1)[close].sum())
        far += float(jerk.sum(-1)[~close].sum())
        by_joint += jerk.sum((0, 1))
    total = sum(skating.values())
    print(f"{args.split}, {args.windows} windows, OOD, + exact: foot skating "
          f"{total / truth_skating:.2f}x the motion's own, by what the plant's leg carries:")
    for c in sorted(skating, key=skating.get, reverse=True):
        print(f"  {c:22s} {spans[c]:5d} plants  {skating[c] / truth_skating:.2f}x  ({skating[c] / total:.0%})")
    print(f"mean jerk {(near + far) / truth_jerk:.2f}x the motion's own: within {NEAR_FRAMES} frames of a "
          f"constrained frame {near / truth_jerk:.2f}x, elsewhere {far / truth_jerk:.2f}x; by joint:")
    print("  " + ", ".join(f"{name} {float(v) / truth_jerk:.2f}x" for name, v in zip(sk.joints, by_joint)))


if __name__ == "__main__":
    main()
