"""Training throughput of a model preset: windows per second through a full
training step (sample, constraints, forward, losses, backward, AdamW).

    python benchmarks/train_throughput.py --cache data/bn2 [--preset cpu] [--batch 64] [--seconds 30]

Window lengths are drawn as in training (10-30 frames); the first steps are
excluded (they build the kernels for each new shape).
"""

from __future__ import annotations

import argparse
import time

import torch

from betweener.constraints import sample_training_masks
from betweener.data import MotionCache, WindowSampler
from betweener.model import PRESETS, LossWeights, SkelBetweener, inputs_from_windows, losses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", default="data/bn2")
    parser.add_argument("--preset", default="cpu", choices=sorted(PRESETS))
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--threads", type=int, default=0, help="0: all cores")
    parser.add_argument("--no-bf16", action="store_true", help="train in float32")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cache = MotionCache(args.cache, "validation")
    sk = cache.skeleton
    model = SkelBetweener(PRESETS[args.preset], sk.parents, sk.feet)
    opt = torch.optim.AdamW(model.parameters(), 1e-3)
    sampler = WindowSampler(cache, args.batch, mirror=True, seed=0)
    g = torch.Generator().manual_seed(0)

    def step() -> int:
        w = sampler.sample()
        b, t, j = w.shape
        masks = sample_training_masks(b, t, j, sk.feet, generator=g)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=not args.no_bf16):
            out = model(inputs_from_windows(w, masks))
        loss = losses(out, w, masks, sk.feet, LossWeights())["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        return b

    warm = time.perf_counter()
    while time.perf_counter() - warm < min(20.0, args.seconds / 2):
        step()
    windows, start = 0, time.perf_counter()
    while time.perf_counter() - start < args.seconds:
        windows += step()
    rate = windows / (time.perf_counter() - start)
    print(f"preset {args.preset} ({model.num_parameters():,} parameters), batch {args.batch}, "
          f"{torch.get_num_threads()} threads, {'float32' if args.no_bf16 else 'bfloat16 autocast'}: "
          f"{rate:.1f} windows/s")


if __name__ == "__main__":
    main()
