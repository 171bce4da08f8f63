"""Which of a run's kept steps could be released: each checkpoint's validation criterion (what
training ranks by) beside what the rig makes of it (the returned motion, product_motion.measure)
on the rows issue 16's release rule weighs, at 5% and OOD, and whether it keeps the OOD bars
(returned jerk <= 3x, foot skating <= 2.5x) with a margin for the test split.

    betweener train --resume ... --keep-steps      # keeps OUT/steps/step_N.pt
    python benchmarks/release_candidates.py runs/cpu15/steps [--windows 500] [--baseline models/skel-betweener-bn2.pt]

Session 17 picked its release this way (docs/results.md, "Session 17"): the test split's OOD
jerk came out 0.03-0.06x above validation's, so a step is marked only below 3x - MARGIN. With
--exact it also measures the "+ exact" OOD jerk and skating, rows every model misses (issue 16's
3x / 2.5x), on which session 18's candidate lost to the bundled model by 0.2%.
"""

import argparse
from pathlib import Path

import torch
from product_motion import measure

from betweener.data.cache import MotionCache
from betweener.models.registry import lineage, load_checkpoint
from betweener.rig.inference import Inbetweener
from betweener.training.train import TrainConfig, selection_score

JERK_BAR, SKATING_BAR, MARGIN = 3.0, 2.5, 0.07


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("steps", help="a folder of checkpoints (a run's steps/), or one checkpoint")
    p.add_argument("--baseline", default=None, help="a checkpoint measured first for comparison (the released one)")
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--windows", type=int, default=500)
    p.add_argument("--exact", action="store_true", help="also the '+ exact' OOD jerk and skating")
    args = p.parse_args()
    torch.set_num_threads(1)
    cache = MotionCache(args.data, "validation")
    folder = Path(args.steps)
    paths = sorted(folder.glob("step_*.pt"), key=lambda q: int(q.stem.split("_")[1])) if folder.is_dir() else [folder]
    print("| checkpoint | criterion | 5%: motion L2P, constraint L2P, jerk, skating | OOD: jerk, skating, "
          "constraint L2P | OOD bars kept |" + (" + exact OOD: jerk, skating |" if args.exact else ""))
    print("| --- | --- | --- | --- | --- |" + (" --- |" if args.exact else ""))
    for path in ([Path(args.baseline)] if args.baseline else []) + paths:
        ckpt = load_checkpoint(path)
        score = selection_score(TrainConfig.from_dict(ckpt["train_config"], checkpoint=True), ckpt["metrics"])
        rig = Inbetweener.load(path, backend="torch")
        a = measure(rig, cache, args.windows, "in-distribution")
        o = measure(rig, cache, args.windows, "ood")
        keeps = o["jerk"] <= JERK_BAR - MARGIN and o["skating"] <= SKATING_BAR - MARGIN
        e = measure(rig, cache, args.windows, "ood", exact=True) if args.exact else None
        print(f"| {path} (step {lineage(ckpt)['steps']:,}) | {score:.5f} | {a['l2p']:.4f} m, {100 * a['constraint_l2p']:.2f} cm, "
              f"{a['jerk']:.2f}x, {a['skating']:.2f}x | {o['jerk']:.2f}x, {o['skating']:.2f}x, "
              f"{100 * o['constraint_l2p']:.2f} cm | {'yes' if keeps else 'no'} |"
              + (f" {e['jerk']:.3f}x, {e['skating']:.3f}x |" if e else ""), flush=True)


if __name__ == "__main__":
    main()
