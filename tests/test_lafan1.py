"""The LAFAN1 transition benchmark (lafan1.py) on generated LAFAN1-shaped takes.

The takes use LAFAN1's 22 joints and hierarchy, LAFAN1 file names
(``{take}_subject{N}.bvh``) and, as in LAFAN1, a Hips joint whose local +Y
axis points forward (the benchmark's facing): the Hips rotation carries a
90 degree turn about X and the offsets of its children are given in that
turned frame, so the body stands upright.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from synthetic import LAFAN1_JOINTS
from torch import nn

from betweener.cli import main
from betweener.core.rotations import quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.lafan1 import (
    N_PAST,
    TRANSITIONS,
    benchmark,
    load_caches,
    markdown_table,
    train_stats,
    window_count,
    window_starts,
)
from betweener.formats.bvh import Bvh, format_bvh
from betweener.models.skel_betweener import ModelConfig, Outputs, SkelBetweener

FPS = 30.0
SPEED = 1.5                     # m/s of the translating take
SPIN = 2.0                      # degrees per frame of the spinning take
TRAIN_TAKES = [("walk1", 1), ("walk2", 1), ("run1", 2), ("walk3", 3), ("dance1", 4), ("jump1", 4)]
TEST_TAKES = {"walk1_subject5.bvh": 185, "walk2_subject5.bvh": 186,
              "translate1_subject5.bvh": 120, "spin1_subject5.bvh": 100}


def take_bvh(frames: int, kind: str = "smooth", seed: int = 0) -> str:
    """A LAFAN1-layout BVH (cm, 30 fps): smooth slow sines, a constant pose translating
    along +Z at SPEED, or a constant pose spinning in place about Y at SPIN deg/frame."""
    rng = np.random.default_rng(seed)
    names = [n for n, _, _ in LAFAN1_JOINTS]
    parents = np.array([p for _, p, _ in LAFAN1_JOINTS], dtype=np.int64)
    offsets = np.array([o for _, _, o in LAFAN1_JOINTS], dtype=np.float64) * 0.01
    for j in np.flatnonzero(parents == 0):          # in the Hips frame, turned by Rx(90): (x, y, z) -> (x, z, -y)
        x, y, z = offsets[j]
        offsets[j] = (x, z, -y)
    rot = ("Zrotation", "Yrotation", "Xrotation")
    channels = [("Xposition", "Yposition", "Zposition") + rot] + [rot] * (len(names) - 1)
    t = np.arange(frames) / FPS
    motion = np.zeros((frames, 3 + 3 * len(names)))
    motion[:, 1] = 0.93
    motion[:, 5] = 90.0                              # Hips Xrotation: local +Y forward
    pose = rng.uniform(-15, 15, (len(names) - 1, 3))
    motion[:, 6:] = pose.reshape(-1)
    if kind == "smooth":
        heading = rng.uniform(-180, 180) + 25 * np.sin(0.4 * t + rng.uniform(0, 6))
        speed = 1.0 + 0.3 * np.sin(0.5 * t)
        motion[:, 0] = np.cumsum(speed * np.sin(np.deg2rad(heading))) / FPS
        motion[:, 2] = np.cumsum(speed * np.cos(np.deg2rad(heading))) / FPS
        motion[:, 1] = 0.93 + 0.03 * np.sin(0.9 * t)
        motion[:, 3] = 4 * np.sin(0.7 * t)
        motion[:, 4] = heading
        motion[:, 5] = 90 + 5 * np.sin(0.6 * t)
        freq = rng.uniform(0.4, 0.9, (len(names) - 1, 3))
        amp = rng.uniform(5, 25, (len(names) - 1, 3))
        phase = rng.uniform(0, 2 * np.pi, (len(names) - 1, 3))
        motion[:, 6:] = (pose + amp * np.sin(freq * t[:, None, None] + phase)).reshape(frames, -1)
    elif kind == "translate":
        motion[:, 2] = SPEED * t
    elif kind == "spin":
        motion[:, 4] = SPIN * np.arange(frames)
    else:
        raise ValueError(kind)
    ends = {j: np.array([0.0, 0.05, 0.0]) for j in range(len(names)) if j not in parents}
    return format_bvh(Bvh(names, parents, offsets, channels, ends, 1 / FPS, motion), unit="cm")


def write_takes(folder, test_seed: int = 100) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for k, (take, subject) in enumerate(TRAIN_TAKES):
        (folder / f"{take}_subject{subject}.bvh").write_text(take_bvh(130, "smooth", seed=k))
    for k, (name, frames) in enumerate(TEST_TAKES.items()):
        kind = "translate" if "translate" in name else "spin" if "spin" in name else "smooth"
        (folder / name).write_text(take_bvh(frames, kind, seed=test_seed + k))


def prepare(folder, out) -> None:
    assert main(["prepare", "lafan1", "--source", str(folder), "--out", str(out), "--quiet", "--workers", "1"]) == 0


@pytest.fixture(scope="module")
def lafan1(tmp_path_factory):
    root = tmp_path_factory.mktemp("lafan1")
    write_takes(root / "bvh")
    prepare(root / "bvh", root / "cache")
    return root / "cache"


@pytest.fixture(scope="module")
def caches(lafan1):
    test, stat_caches = load_caches(lafan1)
    return test, stat_caches, train_stats(stat_caches)


@pytest.fixture(scope="module")
def report(caches):
    test, _, stats = caches
    return benchmark({}, test, stats, progress=False)


def per_take(caches, take: str) -> dict:
    test, _, stats = caches
    return benchmark({}, test, stats, takes=[take], progress=False)["results"]


# ---- windows -------------------------------------------------------------------

def test_window_count_is_the_reference_loop():
    for frames in range(0, 300):
        for window, offset in ((65, 40), (50, 20)):
            i, n = 0, 0
            while i + window < frames:  # the reference's sliding-window loop
                n, i = n + 1, i + offset
            assert window_count(frames, window, offset) == n


def test_test_windows(caches, report):
    test, _, _ = caches
    assert sorted(test.take_names) == sorted(TEST_TAKES)
    assert window_count(185) == 3 and window_count(186) == 4  # i + 65 < T, strictly
    expected = sum(window_count(f) for f in TEST_TAKES.values())
    assert report["windows"] == expected == len(window_starts(test, 65, 40))
    starts = window_starts(test, 65, 40, takes=["walk2_subject5.bvh"])
    k = test.take_names.index("walk2_subject5.bvh")
    assert (starts - test.take_starts[k]).tolist() == [0, 40, 80, 120]
    assert report["transitions"] == list(TRANSITIONS) and report["context_frames"] == N_PAST == 10


# ---- statistics ----------------------------------------------------------------

def _reference_stats(caches_: list[MotionCache]) -> tuple[np.ndarray, np.ndarray]:
    """get_train_stats written out with numpy and the reference's quaternion recipe."""
    def qmul(a, b):
        w0, x0, y0, z0 = a
        w1, x1, y1, z1 = b
        return np.array([w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1, w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                         w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1, w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1])

    def rotate(q, v):
        return qmul(qmul(q, np.r_[0.0, v]), q * np.array([1, -1, -1, -1]))[1:]

    feats = []
    for cache in caches_:
        pos, rot = cache.positions.double().numpy(), cache.rotations.double().numpy()
        for start, length in zip(cache.take_starts.tolist(), cache.take_lengths.tolist()):
            i = 0
            while i + 50 < length:
                p = pos[start + i:start + i + 50].copy()                       # (50, J, 3)
                xz = p[:, 0, [0, 2]].mean(0)
                p[..., 0] -= xz[0]
                p[..., 2] -= xz[1]
                f = rotate(rot[start + i + 9, 0], np.array([0.0, 1.0, 0.0])) * np.array([1, 0, 1])
                f /= np.linalg.norm(f)
                x = np.array([1.0, 0, 0])
                yrot = np.r_[1.0 + x @ f, np.cross(x, f)]
                inv = yrot / np.linalg.norm(yrot) * np.array([1, -1, -1, -1])
                feats.append(np.stack([[rotate(inv, v) for v in frame] for frame in p]).reshape(50, -1))
                i += 20
    x = np.concatenate(feats)
    return x.mean(0), x.std(0)


def test_stats_follow_the_reference_on_subjects_1_to_4(caches):
    test, stat_caches, stats = caches
    assert stats.splits == ("train", "validation")
    assert [c.split for c in stat_caches] == ["train", "validation"]
    assert len(stat_caches[1].take_names) == 1  # prepare held one of the six out for validation
    assert all("subject5" not in n for c in stat_caches for n in c.take_names)
    assert stats.windows == sum(window_count(130, 50, 20) for _ in TRAIN_TAKES)
    mean, std = _reference_stats(stat_caches)
    np.testing.assert_allclose(stats.mean.numpy(), mean, atol=1e-6)
    np.testing.assert_allclose(stats.std.numpy(), std, atol=1e-6)
    assert std.min() > 1e-3


def test_stats_ignore_the_test_takes(tmp_path, caches):
    _, _, stats = caches
    write_takes(tmp_path / "bvh", test_seed=7)  # other subject5 motion, same training takes
    (tmp_path / "bvh" / "extra1_subject5.bvh").write_text(take_bvh(300, "smooth", seed=99))
    prepare(tmp_path / "bvh", tmp_path / "cache")
    _, other = load_caches(tmp_path / "cache")
    again = train_stats(other)
    assert torch.equal(again.mean, stats.mean) and torch.equal(again.std, stats.std)


# ---- metrics -------------------------------------------------------------------

def test_zero_velocity_by_hand(caches):
    """A constant pose moving at SPEED along +Z (its facing): in the window frame the motion
    is along +X, so the zero-velocity error at the k-th transition frame is k v on every
    joint's x, and L2P = mean_k k v sqrt(sum_j 1 / std_jx^2) = (n + 1) / 2 v sqrt(...)."""
    _, _, stats = caches
    res = per_take(caches, "translate1_subject5.bvh")
    v = SPEED / FPS
    per_frame = v * math.sqrt(float((1.0 / stats.std.view(-1, 3)[:, 0].double() ** 2).sum()))
    for n in TRANSITIONS:
        assert res["zero-velocity"]["l2q"][str(n)] == pytest.approx(0.0, abs=1e-5)
        assert res["zero-velocity"]["l2p"][str(n)] == pytest.approx((n + 1) / 2 * per_frame, rel=1e-4)
        # linear motion: interpolation is exact
        assert res["interpolation"]["l2p"][str(n)] == pytest.approx(0.0, abs=1e-3)
        assert res["interpolation"]["l2q"][str(n)] == pytest.approx(0.0, abs=1e-5)


def test_zero_velocity_l2q_by_hand(caches):
    """Spinning about Y at w per frame: every global quaternion is R_y(w t) C_j, so the
    k-th frame's error is |R_y(w k) - 1| on each of the J joints: sqrt(J (2 - 2 cos(w k / 2)))."""
    res = per_take(caches, "spin1_subject5.bvh")
    w = math.radians(SPIN)
    for n in TRANSITIONS:
        expected = np.mean([math.sqrt(22 * (2 - 2 * math.cos(w * k / 2))) for k in range(1, n + 1)])
        assert res["zero-velocity"]["l2q"][str(n)] == pytest.approx(expected, rel=1e-3)
        assert res["interpolation"]["l2q"][str(n)] == pytest.approx(0.0, abs=1e-4)


def test_interpolation_beats_zero_velocity_on_smooth_motion(caches):
    test, _, stats = caches
    res = benchmark({}, test, stats, takes=["walk1_subject5.bvh", "walk2_subject5.bvh"], progress=False)["results"]
    for metric in ("l2q", "l2p", "npss"):
        for n in TRANSITIONS:
            assert res["interpolation"][metric][str(n)] < res["zero-velocity"][metric][str(n)], (metric, n)
    for metric in ("l2q", "l2p"):  # errors grow with the transition length
        values = [res["zero-velocity"][metric][str(n)] for n in TRANSITIONS]
        assert values == sorted(values) and values[0] > 0


class Oracle(nn.Module):
    """Returns the true canonical window: it finds the window in the cache from its keyframes."""

    def __init__(self, cache: MotionCache):
        super().__init__()
        self.cache = cache

    def forward(self, inputs):
        c, (b, t) = self.cache, inputs.masks.keyframes.shape
        local = c.local_rotations[:, 1:]
        out = []
        for i in range(b):
            first, last = inputs.local_rotations[i, 0, 1:], inputs.local_rotations[i, -1, 1:]
            d = (local[: len(local) - t + 1] - first).norm(dim=(1, 2)) + (local[t - 1:] - last).norm(dim=(1, 2))
            out.append(int(d.argmin()))
        w = c.windows(torch.tensor(out), t)
        rot = quaternion_to_matrix(w.rotations)
        return Outputs(w.positions, rot, w.contacts, quaternion_to_matrix(w.local_rotations), w.root_positions,
                       w.positions, rot)


def test_a_model_that_returns_the_truth_scores_zero(caches):
    test, _, stats = caches
    for context in (1, 3):
        res = benchmark({"oracle": Oracle(test)}, test, stats, context=context, progress=False)["results"]
        for n in TRANSITIONS:
            assert res["oracle"]["l2p"][str(n)] == pytest.approx(0.0, abs=1e-4)
            assert res["oracle"]["l2q"][str(n)] == pytest.approx(0.0, abs=1e-4)
            assert res["oracle"]["npss"][str(n)] == pytest.approx(0.0, abs=1e-6)
            assert res["zero-velocity"]["l2p"][str(n)] > 0.01


def test_an_untrained_model_runs_through(caches):
    test, _, stats = caches
    sk = test.skeleton
    torch.manual_seed(0)
    model = SkelBetweener(ModelConfig(width=32, layers=1, heads=2, time_encoding=8), sk.parents, sk.feet).eval()
    rep = benchmark({"untrained": model}, test, stats, transitions=(5, 15), progress=False)
    vals = [v for k in ("l2q", "l2p", "npss") for v in rep["results"]["untrained"][k].values()]
    assert all(math.isfinite(v) for v in vals)
    assert list(rep["results"]) == ["zero-velocity", "interpolation", "untrained"]


# ---- CLI -----------------------------------------------------------------------

def test_cli_writes_the_table(lafan1, tmp_path, capsys):
    out = tmp_path / "reports" / "lafan1.json"
    assert main(["eval", "--protocol", "lafan1", "--data", str(lafan1), "--out", str(out), "--quiet"]) == 0
    table = (tmp_path / "reports" / "lafan1.md").read_text()
    assert table in capsys.readouterr().out
    lines = table.splitlines()
    header = next(ln for ln in lines if ln.startswith("| method"))
    assert header.split(" | ")[1:5] == ["L2Q 5", "L2Q 15", "L2Q 30", "L2Q 45"]
    assert "L2P 30" in header and header.rstrip(" |").endswith("NPSS 45")
    rows = [ln for ln in lines if ln.startswith("| zero-velocity") or ln.startswith("| interpolation")]
    assert len(rows) == 2 and all(len(r.split(" | ")) == 13 for r in rows)
    report = json.loads(out.read_text())
    assert report["protocol"] == "lafan1" and report["windows"] == sum(window_count(f) for f in TEST_TAKES.values())
    assert set(report["results"]["interpolation"]) == {"l2q", "l2p", "npss"}
    assert markdown_table(report) == table


def test_cli_runs_checkpoints(lafan1, tmp_path, capsys):
    from betweener.models.registry import architecture, save_checkpoint
    from betweener.models.twostage import TwoStageConfig
    from betweener.training.train import TrainConfig

    sk = MotionCache(lafan1, "test").skeleton
    torch.manual_seed(0)
    paths = []
    for arch, cfg in (("skel-betweener", ModelConfig(width=32, layers=1, heads=2, time_encoding=8)),
                      ("twostage", TwoStageConfig(width=32, layers=1, heads=2))):
        paths.append(tmp_path / f"{arch}.pt")
        save_checkpoint(paths[-1], architecture(arch).build(cfg, sk), sk, TrainConfig(arch=arch))
    args = ["eval", "--protocol", "lafan1", "--data", str(lafan1), "--quiet"]
    assert main(args + [a for p in paths for a in ("--checkpoint", str(p))]) == 0
    rows = [ln.split(" | ")[0] for ln in capsys.readouterr().out.splitlines() if ln.startswith("| ")]
    assert rows[2:] == ["| zero-velocity", "| interpolation", "| skel-betweener", "| twostage"]
    assert main(args + ["--protocol", "ood"]) == 2


def test_cli_refuses_a_cache_that_is_not_lafan1(tmp_path, capsys):
    src = tmp_path / "takes"
    src.mkdir()
    (src / "take_001.bvh").write_text(take_bvh(80, seed=1))
    assert main(["prepare", "bvh", "--source", str(src), "--out", str(tmp_path / "c"), "--quiet", "--workers", "1"]) == 0
    assert main(["eval", "--protocol", "lafan1", "--data", str(tmp_path / "c"), "--quiet"]) == 2
    assert "prepare lafan1" in capsys.readouterr().err
    assert main(["eval", "--protocol", "lafan1", "--data", str(tmp_path / "none"), "--quiet"]) == 2
    assert "not bundled" in capsys.readouterr().err
