#!/usr/bin/env python3
"""Train SKEL-Betweener on a CUDA machine that has PyTorch and nothing else (no network).

Two steps, the first here and the second there:

  .venv/bin/python scripts/train_gpu.py pack --resume runs/v2/last.pt
      writes gpu/ (git-ignored): the cache's train and validation splits with
      16-bit quaternions (data.pack_cache, about 43 MB) and the checkpoint to
      continue, gpu/resume.pt.

  python scripts/train_gpu.py run --minutes 9 [--batch-size 512]
      on the GPU machine, from the repository root with gpu/ beside it:
      continues gpu/resume.pt exactly (model, optimizer, schedule, RNG) on
      CUDA and writes OUT (default $OUT, else gpu/out): last.pt, best.pt,
      log.csv and training_curve.png. Bring OUT/last.pt back and resume it
      here (``betweener train --resume``) or release it.

  .venv/bin/python scripts/train_gpu.py run --dry-run
      the same code path on this CPU for a few steps on a tiny batch: what
      the tests run, so the GPU step is known to work before it is lent.

Size: the device carries the working tree (26 MB of tracked files at
session 7, 24 MB of them checkpoints) and at most 64 MiB in all, so with the
44 MB cache it is 3 MB over; until the cache is cut down (a subset of the
train takes, or fewer bits), carry gpu/ from a checkout without the
editing and TwoStage checkpoints.

The script needs only torch and numpy there: it puts src/ on the path (the
package is not installed there), and tqdm, the one other import of
training, is carried from .venv (the device tool's ``carry``:
``.venv/lib/python3.11/site-packages/tqdm``) or replaced by a plain loop.
"""

from __future__ import annotations

import argparse
import glob
import os
import shutil
import sys
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GPU = ROOT / "gpu"


def _paths() -> None:
    """src/ first; a carried tqdm after the machine's own packages."""
    sys.path.insert(0, str(ROOT / "src"))
    sys.path.extend(glob.glob(str(ROOT / ".venv/lib/python3*/site-packages")))
    try:
        import tqdm  # noqa: F401
    except ImportError:  # no progress bars, the same training
        module = types.ModuleType("tqdm")

        class _Bar:
            def __init__(self, *args, **kwargs):
                pass

            def __getattr__(self, name):
                return lambda *args, **kwargs: print(*args) if name == "write" else None

        module.tqdm = _Bar
        sys.modules["tqdm"] = module


def pack(args: argparse.Namespace) -> int:
    from betweener.data.cache import pack_cache

    size = pack_cache(args.cache, GPU / "cache")
    shutil.copyfile(args.resume, GPU / "resume.pt")
    total = size + (GPU / "resume.pt").stat().st_size
    print(f"wrote {GPU}: cache {size / 1e6:.1f} MB, checkpoint from {args.resume}; {total / 1e6:.1f} MB in all")
    return 0


def run(args: argparse.Namespace) -> int:
    import torch

    from betweener.models.registry import load_checkpoint
    from betweener.training.train import TrainConfig, train

    resume = Path(args.resume)
    state = load_checkpoint(resume)
    cfg = TrainConfig.from_dict(state["train_config"], checkpoint=True)
    cfg.data = str(args.cache)
    cfg.out = str(args.out or os.environ.get("OUT") or GPU / "out")
    cfg.threads = 0
    if args.batch_size:
        cfg.batch_size = args.batch_size
    if args.dry_run:
        cfg.batch_size, cfg.eval_windows, cfg.eval_every = 4, 8, 2
        max_steps, minutes = 2, None
    else:
        if not torch.cuda.is_available():
            print("error: no CUDA device here (use --dry-run to check the script on a CPU)", file=sys.stderr)
            return 1
        max_steps, minutes = args.max_steps, args.minutes
    device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "CPU (dry run)"
    print(f"training {resume} from step {state['step']} on {device}, batch {cfg.batch_size}, into {cfg.out}")
    last = train(cfg, resume=str(resume), max_steps=max_steps, max_minutes=minutes, progress=not args.dry_run)
    print(f"step {last['step']}: validation L2P {last['val_l2p']:.4f} m ({last['val_l2p_ratio']:.3f} x interpolation), "
          f"OOD constraint L2P {last['val_ood_constraint_l2p']:.4f} m; {cfg.out}/last.pt")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("pack", help="here: write gpu/ (packed cache + checkpoint to continue)")
    p.add_argument("--cache", default=str(ROOT / "data/bn2"), help="prepared cache (betweener prepare)")
    p.add_argument("--resume", default=str(ROOT / "models/skel-betweener-bn2.pt"), help="checkpoint to continue")
    p.set_defaults(func=pack)
    p = sub.add_parser("run", help="there: continue gpu/resume.pt on CUDA (or --dry-run here)")
    p.add_argument("--cache", default=str(GPU / "cache"))
    p.add_argument("--resume", default=str(GPU / "resume.pt"))
    p.add_argument("--out", default=None, help="run folder (default $OUT, else gpu/out)")
    p.add_argument("--minutes", type=float, default=9.0, help="stop after so many minutes of training")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None, help="default: the checkpoint's own")
    p.add_argument("--dry-run", action="store_true", help="two tiny steps on the CPU: checks the script")
    p.set_defaults(func=run)
    args = parser.parse_args()
    _paths()
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
