"""scripts/train_gpu.py: the packed cache reads as the original, and the GPU run works as a CPU dry run."""

import subprocess
import sys
from pathlib import Path

import torch

from betweener.data.cache import MotionCache, pack_cache
from betweener.models.registry import load_checkpoint, save_checkpoint
from betweener.models.skel_betweener import ModelConfig, SkelBetweener
from betweener.training.train import TrainConfig

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "train_gpu.py"


def test_packed_cache_reads_as_the_original(tmp_path, sample_cache_with_validation):
    size = pack_cache(sample_cache_with_validation, tmp_path / "packed")
    assert size < sum(f.stat().st_size for f in Path(sample_cache_with_validation).iterdir())
    a, b = MotionCache(sample_cache_with_validation, "train"), MotionCache(tmp_path / "packed", "train")
    qa, qb = a.local_rotations.double(), b.local_rotations.double()
    aligned = qb * torch.sign((qa * qb).sum(-1, keepdim=True))
    assert 4 * torch.asin((qa - aligned).norm(dim=-1) / 2).max() < 1e-4         # the angle between them, radians
    assert (a.positions - b.positions).norm(dim=-1).max() < 2e-4                # meters, after FK
    assert torch.equal(a.root_positions, b.root_positions) and torch.equal(a.contacts, b.contacts)


def test_gpu_training_script_dry_run_continues_a_checkpoint(tmp_path, sample_cache_with_validation):
    cache = MotionCache(sample_cache_with_validation, "train")
    sk = cache.skeleton
    cfg = TrainConfig(data=str(sample_cache_with_validation), model=ModelConfig(width=32, layers=2, heads=2,
                                                                                time_encoding=8))
    model = SkelBetweener(cfg.model, sk.parents, sk.feet)
    opt = torch.optim.AdamW(model.parameters())
    start = tmp_path / "start.pt"
    save_checkpoint(start, model, sk, cfg, opt, step=7)
    pack_cache(sample_cache_with_validation, tmp_path / "packed")
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, str(SCRIPT), "run", "--dry-run", "--cache", str(tmp_path / "packed"),
                          "--resume", str(start), "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert load_checkpoint(out / "last.pt")["step"] == 9 and (out / "log.csv").exists()
