"""Long shots, coarse to fine (longshot.py), through the rig's Inbetweener."""

from contextlib import contextmanager

import numpy as np
import pytest
import torch

from betweener.data.windows import MAX_FRAMES
from betweener.formats.motion import load_motion
from betweener.models.skel_betweener import ModelConfig, SkelBetweener
from betweener.rig.inference import Inbetweener, request_from_motion
from betweener.rig.longshot import coarse_grid, coarse_request, fine_keys, plan_joints
from betweener.rig.request import parse_request


@pytest.fixture(scope="module")
def take(walk):
    return load_motion(walk).with_contacts()


@pytest.fixture(scope="module")
def rig(take):
    sk = take.skeleton
    torch.manual_seed(0)
    net = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8), sk.parents, sk.feet)
    torch.nn.init.normal_(net.decoder.net[-1].weight, std=0.05)
    return Inbetweener(net, sk)


@pytest.mark.parametrize("frames", [31, 61, 121, 240, 500])
def test_coarse_grid_and_fine_segments_cover_the_window(frames):
    grid, stride = coarse_grid(frames)
    assert len(grid) == MAX_FRAMES and grid[0] == 0 and grid[-1] == frames - 1
    assert (grid[1:] > grid[:-1]).all() and stride == pytest.approx((frames - 1) / (MAX_FRAMES - 1))
    keys = fine_keys(frames, grid, [0, 77 % frames, frames - 1])
    assert keys[0] == 0 and keys[-1] == frames - 1 and (77 % frames) in keys
    assert max(b - a + 1 for a, b in zip(keys[:-1], keys[1:])) <= MAX_FRAMES + int(stride)


def test_a_long_window_is_one_call_with_exact_keyframes_and_its_constraints_acting(rig, take):
    n = min(take.num_frames, 200)
    req = request_from_motion(take, 0, n, positions=[(n // 2, "Hand_L")])
    out = rig(req)
    rot, root = np.asarray(out["rotations"]), np.asarray(out["root_positions"])
    assert rot.shape == (n, 21, 4)
    for f in (0, n - 1):
        assert np.array_equal(rot[f], take.local_rotations[f]) and np.array_equal(root[f], take.root_positions[f])
    moved = request_from_motion(take, 0, n, positions=[(n // 2, "Hand_L")])
    moved["constraints"][0]["position"][1] += 0.3
    moved["options"] = {"exact": True}
    hand = np.asarray(rig(moved)["positions"])[n // 2, take.skeleton.index("Hand_L")]
    assert np.linalg.norm(hand - moved["constraints"][0]["position"]) < 1e-6


@contextmanager
def counted_passes(rig):
    """The (frames, stride) of every network pass ``rig`` runs inside the block, its cache emptied first."""
    calls = []
    window = rig._window

    def counting(r, masks, stride):
        calls.append((r.frames, stride))
        return window(r, masks, stride)

    rig._window = counting
    rig._passes.clear()
    try:
        yield calls
    finally:
        rig._window = window


def test_an_edit_in_one_place_reruns_one_segment(rig, take):
    n = min(take.num_frames, 200)
    with counted_passes(rig) as calls:
        base = request_from_motion(take, 0, n, positions=[(n // 2, "Hand_L")])
        first = np.asarray(rig(base)["positions"])
        runs = len(calls)
        assert runs >= 3 and calls[0][1] > 1                                   # coarse, then the segments
        base["constraints"][0]["position"][0] += 0.05
        second = np.asarray(rig(base)["positions"])
        assert len(calls) == runs + 1 and calls[-1][1] == 1.0                  # the touched segment alone
    changed = np.linalg.norm(second - first, axis=-1).max(-1) > 0
    assert changed[n // 2] and not changed[:5].any() and not changed[-5:].any()


def test_coarse_pass_gets_the_root_constraints_at_their_nearest_samples(rig, take):
    n = 150
    req = request_from_motion(take, 0, n, positions=[(40, "Hips"), (41, "Hand_L")])
    r = parse_request(req, take.skeleton)
    grid, stride = coarse_grid(n)
    c = coarse_request(r, grid)
    sample = round(40 / stride)
    assert c.masks.position[0, sample, 0] and c.masks.position[0, 1:-1].sum() == 1   # the hand waits for the fine pass
    np.testing.assert_allclose(c.positions[0, sample, 0], r.positions[0, 40, 0])


def test_a_long_window_goes_through_a_second_level_and_no_pass_is_longer_than_training(rig, take):
    n = min(take.num_frames, 200)
    assert n >= 120
    with counted_passes(rig) as calls:
        rig(request_from_motion(take, 0, n, positions=[(n // 2, "Hand_L")]))
    strides = [s for _, s in calls]
    assert strides[0] > 2 and any(1 < s <= 2 for s in strides) and strides.count(1.0) >= n // MAX_FRAMES
    assert all(frames <= MAX_FRAMES for frames, _ in calls)


def test_a_model_without_a_stride_makes_long_windows_by_its_long_shot_model(rig, take, tmp_path):
    sk = take.skeleton
    path = _saved(tmp_path / "long.pt", rig.model, sk)
    torch.manual_seed(1)
    plain = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8, stride_input=False), sk.parents,
                          sk.feet)
    short_req = request_from_motion(take, 0, 30, positions=[(15, "Hand_L")])
    n = min(take.num_frames, 200)
    long_req = request_from_motion(take, 0, n, positions=[(n // 2, "Hand_L")])
    with_long = Inbetweener(plain, sk, long_model=path)
    alone = Inbetweener(plain, sk)
    assert with_long(short_req) == alone(short_req)                            # short windows: the model itself
    long_model = Inbetweener.load(path, backend="torch")
    assert with_long(long_req) == long_model(long_req)                         # long ones: its long-shot model
    assert with_long(long_req) != alone(long_req)                              # (alone: one pass of 200 frames)
    with pytest.raises(ValueError, match="long-shot model takes a stride"):
        Inbetweener(plain, sk, long_model=_saved(tmp_path / "plain.pt", plain, sk))(long_req)


def _saved(path, model, sk):
    from betweener.models.registry import save_checkpoint
    from betweener.training.train import TrainConfig

    save_checkpoint(path, model, sk, TrainConfig())
    return path


def test_the_plan_joints_are_the_root_and_the_legs(take):
    sk = take.skeleton
    names = {sk.joints[j] for j in plan_joints(sk.parents, sk.feet)}
    assert names == {"Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R",
                     "Toes_R"}


def test_coarse_pass_gets_the_legs_constraints_on_its_own_samples_only(take):
    sk = take.skeleton
    n = 150
    grid, _ = coarse_grid(n)
    on, off = int(grid[7]), int(grid[12]) + 1           # a sample's own frame, and one frame past another
    req = request_from_motion(take, 0, n, positions=[(on, "Foot_L"), (off, "Foot_R"), (on, "Hand_L")],
                              rotations=[(on, "LowerLeg_R")])
    r = parse_request(req, sk)
    c = coarse_request(r, grid, plan_joints(sk.parents, sk.feet))
    foot, shin = sk.index("Foot_L"), sk.index("LowerLeg_R")
    interior = slice(1, -1)
    assert c.masks.position[0, 7, foot] and c.masks.position[0, interior].sum() == 1   # not the hand, not off the grid
    np.testing.assert_allclose(c.positions[0, 7, foot], r.positions[0, on, foot])
    assert c.masks.rotation[0, 7, shin] and c.masks.rotation[0, interior].sum() == 1
    torch.testing.assert_close(c.rotations[0, 7, shin], r.rotations[0, on, shin])
    assert not coarse_request(r, grid).masks.position[0, interior].any()               # no plan: the root alone


def test_an_edit_of_a_foot_on_a_coarse_sample_makes_the_plan_again(rig, take):
    n = min(take.num_frames, 200)
    grid, _ = coarse_grid(n)
    frame = int(grid[len(grid) // 2])
    with counted_passes(rig) as calls:
        base = request_from_motion(take, 0, n, positions=[(frame, "Foot_L")])
        first = np.asarray(rig(base)["positions"])
        runs = len(calls)
        base["constraints"][0]["position"][0] += 0.05
        second = np.asarray(rig(base)["positions"])
    again = [stride for _, stride in calls[runs:]]
    assert again[0] > 1 and again.count(1.0) >= n // MAX_FRAMES                 # the coarse pass, then every segment
    assert not np.array_equal(first, second)


def test_joins_turn_smoothly_and_nothing_else_moves():
    from betweener.core.rotations import random_quaternion
    from betweener.rig.longshot import JOIN, smooth_joins

    t = 40
    g = torch.Generator().manual_seed(0)
    local = random_quaternion((t, 3), generator=g).double()
    root = torch.zeros(t, 3, dtype=torch.float64)
    root[:20, 0] = torch.arange(20.0)            # a kink at frame 19: 1 m/frame, then standing
    root[20:, 0] = 19.0
    q, r = smooth_joins(local, root, [19], [0, t - 1])
    far = (torch.arange(t) - 19).abs() > JOIN
    assert torch.equal(q[far], local[far]) and torch.equal(r[far], root[far])
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(t, 3, dtype=torch.float64))
    accel = lambda x: (x[2:] - 2 * x[1:-1] + x[:-2]).norm(dim=-1).max()
    assert accel(r) < 0.5 * accel(root)          # the kink is rounded off
