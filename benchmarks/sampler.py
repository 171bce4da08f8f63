"""Training-window throughput from a prepared cache, on one core.

    python benchmarks/sampler.py --cache data/bn2 [--batch 64] [--seconds 10]

Each window counted is what training consumes: sampled, canonicalised
(forward kinematics), given random constraints, and turned into the
initial guess and node features.
"""

from __future__ import annotations

import argparse
import time

import torch

from betweener.data.cache import MotionCache, WindowSampler
from betweener.models.features import features, initial_guess
from betweener.models.masks import sample_training_masks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", default="data/bn2")
    parser.add_argument("--split", default="train")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--mirror", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    cache = MotionCache(args.cache, args.split)
    sampler = WindowSampler(cache, batch_size=args.batch, mirror=args.mirror, seed=0)
    load = time.perf_counter() - t0
    g = torch.Generator().manual_seed(0)
    sampler.sample()  # warm up
    windows, start = 0, time.perf_counter()
    while time.perf_counter() - start < args.seconds:
        w = sampler.sample()
        b, t, j = w.shape
        masks = sample_training_masks(b, t, j, cache.skeleton.feet, generator=g)
        pos, rot, con = initial_guess(w.positions, w.rotations, w.contacts, masks, cache.skeleton.feet)
        features(pos, rot, con)
        windows += b
    rate = windows / (time.perf_counter() - start)
    print(f"cache {args.cache}/{args.split}: {cache.num_frames} frames, loaded in {load:.1f} s")
    print(f"{rate:,.0f} windows/s (batch {args.batch}, {args.threads} thread(s), mirror={args.mirror})")


if __name__ == "__main__":
    main()
