"""SKEL-Betweener* (editing.py): paired data, the base-motion start, its loss and training."""

import json

import pytest
import torch

from betweener.cli import main
from betweener.constraints import Masks, keyframe_masks
from betweener.data import MotionCache, WindowSampler
from betweener.editing import (base_motion_loss, drag, edit_masks, far_frames, preservation_weights, random_bases,
                               sample_edit_masks, truth_bases, with_base)
from betweener.model import LossWeights, ModelConfig, SkelBetweener, inputs_from_windows
from betweener.train import TrainConfig, load_checkpoint, save_checkpoint

TINY = ModelConfig(width=32, layers=2, heads=2, time_encoding=8, temporal_radius=1)


@pytest.fixture(scope="module")
def cache(sample_cache):
    return MotionCache(sample_cache, "train")


def _editor(sk, editing=True, seed=0):
    torch.manual_seed(seed)
    model = SkelBetweener(ModelConfig(**{**TINY.__dict__, "editing": editing}), sk.parents, sk.feet)
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.05)
    return model.eval()


def test_pair_sets_are_disjoint_and_both_keep_the_keyframes():
    g = torch.Generator().manual_seed(0)
    a, b = sample_edit_masks(64, 20, 21, (15, 19), p_max=0.3, generator=g)
    interior = ~a.keyframes[..., None]
    assert not (a.position & (b.position | b.rotation) & interior).any()
    assert not (a.rotation & interior).any() and not (a.contact & interior).any()  # A holds positions only
    assert a.position.sum() > 0 and b.position.sum() > 0
    for m in (a, b):
        assert m.position[:, [0, -1]].all() and m.rotation[:, [0, -1]].all() and torch.equal(m.keyframes, a.keyframes)


def test_the_base_motion_is_the_start_and_changing_it_changes_the_output(cache):
    sk = cache.skeleton
    model = _editor(sk)
    w = WindowSampler(cache, 4, 16, 16, seed=0).sample()
    keys = keyframe_masks(4, 16, sk.num_joints)
    with pytest.raises(ValueError, match="base motion"):
        model(inputs_from_windows(w, keys))
    with torch.no_grad():
        a = model(with_base(inputs_from_windows(w, keys), truth_bases(w)))
        b = model(with_base(inputs_from_windows(w, keys), random_bases(w)))
        zero = SkelBetweener(ModelConfig(**{**TINY.__dict__, "editing": True}), sk.parents, sk.feet).eval()
        same = zero(with_base(inputs_from_windows(w, keys), truth_bases(w)))
    assert (a.fk_positions - b.fk_positions).abs().max() > 0.05
    # an untrained editing model returns its base motion (here the truth), as SKEL-Betweener returns the guess
    torch.testing.assert_close(same.fk_positions, w.positions, atol=2e-4, rtol=0)


def test_preservation_weights_rise_away_from_the_edits():
    keys = keyframe_masks(2, 12, 3)
    pos = keys.position.clone()
    pos[0, 4, 1] = True                       # window 0: one edit at frame 4; window 1: none
    w = preservation_weights(Masks(keys.keyframes, pos, keys.rotation, keys.contact), ramp=4)
    assert w[0, 4] == 0 and w[0, 6] == 0.5 and w[0, 8] == 1 and w[0, 0] == 1  # keyframes do not count
    assert (w[1] == 1).all()


def test_base_motion_loss_is_zero_on_the_base_and_ignores_edited_frames(cache):
    sk = cache.skeleton
    w = WindowSampler(cache, 2, 12, 12, seed=1).sample()
    keys = keyframe_masks(2, 12, sk.num_joints)
    zero = SkelBetweener(ModelConfig(**{**TINY.__dict__, "editing": True}), sk.parents, sk.feet).eval()
    out = zero(with_base(inputs_from_windows(w, keys), truth_bases(w)))
    ones = torch.ones(2, 12)
    assert base_motion_loss(out, truth_bases(w), ones, LossWeights()) < 1e-3
    assert base_motion_loss(out, random_bases(w), ones, LossWeights()) > 0.05
    assert base_motion_loss(out, random_bases(w), torch.zeros(2, 12), LossWeights()) == 0


def test_benchmark_edits_drag_a_frame_together():
    g = torch.Generator().manual_seed(3)
    keys = keyframe_masks(8, 15, 21)
    b = edit_masks(keys, g)
    edits = b.constrained().position
    assert (edits.sum(dim=(1, 2)) == 8).all() and (edits.any(dim=2).sum(dim=1) == 2).all()
    pos = torch.randn(8, 15, 21, 3, dtype=torch.float64)
    moved = drag(pos, edits, 0.28, g)
    delta = moved - pos
    assert (delta[~edits] == 0).all() and (delta.norm(dim=-1) <= 0.28 + 1e-9).all()
    for i in range(8):  # one offset per edited frame
        for f in edits[i].any(dim=1).nonzero()[:, 0]:
            d = delta[i, f][edits[i, f]]
            torch.testing.assert_close(d, d[:1].expand_as(d))
    far = far_frames(b, 4)
    assert not far[:, [0, -1]].any()


def _tiny_config(tmp_path, cache_dir, **kw):
    cfg = {"data": str(cache_dir), "out": str(tmp_path / "run"), "batch_size": 4, "steps": 4,
           "eval_every": 2, "eval_windows": 8, "warmup_steps": 1, "threads": 1,
           "model": {"width": 32, "layers": 2, "heads": 2, "time_encoding": 8, "temporal_radius": 1}, **kw}
    path = tmp_path / "edit.json"
    path.write_text(json.dumps(cfg))
    return path


@pytest.mark.parametrize("base", ["model", "random"])
def test_editing_training_from_an_inbetweening_model(tmp_path, sample_cache_with_validation, base):
    sk = MotionCache(sample_cache_with_validation, "train").skeleton
    inbetweener = tmp_path / "inbetweener.pt"
    save_checkpoint(inbetweener, _editor(sk, editing=False), sk, TrainConfig())
    cfg = _tiny_config(tmp_path, sample_cache_with_validation, base=base, base_model=str(inbetweener),
                       init=str(inbetweener))
    assert main(["train", "--config", str(cfg), "--quiet"]) == 0
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert state["model_config"]["editing"] and state["step"] == 4
    assert state["metrics"]["loss_bm"] >= 0 and state["metrics"]["base_l2p"] > 0


def test_an_editing_config_must_name_a_known_base():
    with pytest.raises(ValueError, match="base"):
        TrainConfig(base="mocap")
    assert TrainConfig(base="random").model.editing and not TrainConfig().model.editing
