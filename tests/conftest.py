"""Shared fixtures: the sample takes and small generated skeletons."""

import os
from pathlib import Path

import pytest
import torch

SAMPLES = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "samples"


def pytest_configure(config):
    """Under pytest-xdist (`make test` runs two workers) each worker and the servers and commands it
    starts use one thread: two workers of two torch threads each on two cores spun for each
    other's cores, and starved the browser tests' chromium of the frames they measure."""
    if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
        os.environ["OMP_NUM_THREADS"] = "1"
        torch.set_num_threads(1)


def sample_files() -> list[Path]:
    return sorted(SAMPLES.glob("*.bvh")) if SAMPLES.is_dir() else []


@pytest.fixture(scope="session")
def samples() -> list[Path]:
    files = sample_files()
    if not files:
        pytest.skip(f"sample takes not found at {SAMPLES}")
    return files


@pytest.fixture(scope="session")
def walk(samples) -> Path:
    return next(p for p in samples if "walk_normal" in p.name)


@pytest.fixture(scope="session")
def sample_cache(tmp_path_factory, samples) -> Path:
    """A cache prepared from the sample takes (all in the train split)."""
    from betweener.data.prepare import iter_folder_bvh, prepare

    out = tmp_path_factory.mktemp("cache")
    prepare(iter_folder_bvh(SAMPLES), out, lambda name: "train", "samples", progress=False, workers=1)
    return out


@pytest.fixture(scope="session")
def sample_cache_with_validation(tmp_path_factory, samples) -> Path:
    """A cache of the sample takes with the normal walk as the validation split."""
    from betweener.data.prepare import iter_folder_bvh, prepare

    out = tmp_path_factory.mktemp("cachev")
    prepare(iter_folder_bvh(SAMPLES), out, lambda n: "validation" if "walk_normal" in n else "train",
            "samples", progress=False, workers=1)
    return out


@pytest.fixture(scope="session")
def model():
    """A tiny Inbetweener with a non-zero decoder on the bundled model's skeleton (no data needed)."""
    from betweener.models.registry import DEFAULT_CHECKPOINT, load_model
    from betweener.models.skel_betweener import ModelConfig, SkelBetweener
    from betweener.rig.inference import Inbetweener

    _, sk, _ = load_model(DEFAULT_CHECKPOINT)
    torch.manual_seed(0)
    net = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8), sk.parents, sk.feet)
    torch.nn.init.normal_(net.decoder.net[-1].weight, std=0.05)
    return Inbetweener(net, sk)


@pytest.fixture(scope="session")
def editing_model(model):
    """The tiny model with a tiny editing model (SKEL-Betweener*, non-zero decoder) beside it."""
    from betweener.models.skel_betweener import ModelConfig, SkelBetweener
    from betweener.rig.inference import Inbetweener

    torch.manual_seed(1)
    sk = model.skeleton
    net = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8, editing=True), sk.parents, sk.feet)
    torch.nn.init.normal_(net.decoder.net[-1].weight, std=0.05)
    return Inbetweener(model.model, sk, editing_model=Inbetweener(net, sk), neutral_pose=model.neutral_pose)
