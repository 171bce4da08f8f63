"""Training throughput: windows per second through a full training step
(sample, constraints, forward, losses, backward, AdamW), for each preset and
precision asked for, in one run on the same machine (the CPU is printed).

    python benchmarks/train_throughput.py --cache data/bn2 [--preset cpu-paper cpu] \\
        [--precision auto fp32 bf16] [--batch 64] [--seconds 30]

``auto`` is what ``betweener train`` uses: bfloat16 autocast where the CPU
runs it natively (AMX or AVX512-BF16), float32 elsewhere (emulated bfloat16
was 7x slower on an AVX2-only CPU). Window lengths and strides are drawn as
in training; the first steps are excluded (they build the kernels for each
new shape).
"""

from __future__ import annotations

import argparse
import platform
import time

import torch

from betweener.data.cache import MotionCache, WindowSampler
from betweener.models.masks import sample_training_masks
from betweener.models.skel_betweener import PRESETS, LossWeights, SkelBetweener, inputs_from_windows, losses
from betweener.training.train import cpu_name, native_bf16


def throughput(cache: MotionCache, preset: str, bf16: bool, batch: int, seconds: float) -> tuple[float, int]:
    """(windows/s, parameters) of training steps of ``preset``."""
    sk = cache.skeleton
    cfg = PRESETS[preset]
    model = SkelBetweener(cfg, sk.parents, sk.feet)
    opt = torch.optim.AdamW(model.parameters(), 1e-3)
    sampler = WindowSampler(cache, batch, mirror=True, seed=0, strided=0.3 if cfg.stride_input else 0.0)
    g = torch.Generator().manual_seed(0)

    def step() -> int:
        w = sampler.sample()
        b, t, j = w.shape
        masks = sample_training_masks(b, t, j, sk.feet, generator=g)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(inputs_from_windows(w, masks))
        loss = losses(out, w, masks, sk.feet, LossWeights())["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        return b

    warm = time.perf_counter()
    while time.perf_counter() - warm < min(10.0, seconds / 2):
        step()
    windows, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        windows += step()
    return windows / (time.perf_counter() - start), model.num_parameters()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", default="data/bn2")
    parser.add_argument("--preset", nargs="+", default=["cpu-paper", "cpu"], choices=sorted(PRESETS))
    parser.add_argument("--precision", nargs="+", default=["auto"], choices=["auto", "fp32", "bf16"])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--threads", type=int, default=0, help="0: all cores")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cache = MotionCache(args.cache, "validation")
    print(f"CPU: {cpu_name()} ({platform.machine()}), native bfloat16: {native_bf16()}, "
          f"{torch.get_num_threads()} threads, torch {torch.__version__}")
    for preset in args.preset:
        for precision in args.precision:
            bf16 = native_bf16() if precision == "auto" else precision == "bf16"
            rate, params = throughput(cache, preset, bf16, args.batch, args.seconds)
            print(f"preset {preset} ({params:,} parameters), batch {args.batch}, precision {precision} "
                  f"({'bfloat16 autocast' if bf16 else 'float32'}): {rate:.1f} windows/s")


if __name__ == "__main__":
    main()
