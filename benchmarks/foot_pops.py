"""How often the rig's returned motion makes a foot jump: windows whose largest foot step (cm per
frame, either foot) exceeds the mocap's own largest by 10 or 20 cm, on the eval's own windows and
constraints, at 5% and OOD. Also how far the mocap's own foot moves between the first and last
frame of a true contact span that holds both keyframes (what footlock.SPLIT is set against).

    python benchmarks/foot_pops.py [--checkpoint ...] [--windows 500] [--seed 11]

footlock.py's module docstring quotes this command (session 20: a span pinned to one keyframe's
foot jumped into the other keyframe, and two spans' blends switched pins in one frame).
"""

import argparse

import torch
from tqdm import tqdm

from betweener.core.footlock import contact_spans
from betweener.core.rotations import quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import PROTOCOL_SEEDS, fixed_windows, product_motion
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.rig.inference import Inbetweener


def largest_steps(positions: torch.Tensor, feet: list[int]) -> torch.Tensor:
    """(B,) the largest frame-to-frame step (cm) of any foot in positions (B, T, J, 3)."""
    step = 100 * (positions[:, 1:, feet] - positions[:, :-1, feet]).double().norm(dim=-1)   # (B, T-1, F)
    return step.amax((1, 2))


def keyed_span_drift(w, feet: list[int]) -> list[float]:
    """The mocap's foot travel (cm, first frame to last) over each true contact span that holds both
    keyframes of a window (the whole window), for the windows of batch ``w``."""
    out = []
    for b in range(w.shape[0]):
        for f in feet:
            if contact_spans((w.contacts[b, :, f] > 0.5).numpy()) == [(0, w.shape[1] - 1)]:
                out.append(100 * float((w.positions[b, -1, f] - w.positions[b, 0, f]).norm()))
    return out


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
    feet = list(cache.skeleton.feet)
    windows = fixed_windows(cache, args.windows, args.seed)
    drift = torch.tensor([d for w in windows for d in keyed_span_drift(w, feet)])
    print(f"true contact spans holding both keyframes: {len(drift)}; the mocap's foot moves {float(drift.median()):.1f} cm "
          f"over one (median), {float(drift.quantile(0.99)):.1f} cm at the 99th percentile, {float(drift.max()):.1f} cm at most")
    for name in ("in-distribution", "ood"):
        g = torch.Generator().manual_seed(args.seed * 100 + PROTOCOL_SEEDS.index(name))   # the eval's own draws
        excess = []
        for w in tqdm(windows, desc=name):
            masks, tp, tr = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations), protocol(name), g)
            pos, _ = product_motion(rig, w, masks, tp, tr)
            excess.append(largest_steps(pos, feet) - largest_steps(w.positions, feet))
        excess = torch.cat(excess)
        print(f"{name}: of {len(excess)} windows, a foot steps 10 cm past the mocap's largest step in "
              f"{int((excess > 10).sum())}, 20 cm in {int((excess > 20).sum())}; at most {float(excess.max()):.1f} cm")


if __name__ == "__main__":
    main()
