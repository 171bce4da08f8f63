"""SKEL-Betweener* (models/base_motion.py, training/editing.py): paired data, the base-motion start, its loss and training."""

import json

import numpy as np
import pytest
import torch
from test_model import _tiny_config

from betweener.cli import main
from betweener.data.cache import MotionCache, WindowSampler
from betweener.evaluation.editing import drag, edit_masks, far_frames
from betweener.models.base_motion import random_bases, truth_bases, with_base
from betweener.models.masks import Masks, keyframe_masks
from betweener.models.registry import load_checkpoint, save_checkpoint
from betweener.models.skel_betweener import LossWeights, ModelConfig, SkelBetweener, inputs_from_windows
from betweener.training.editing import base_motion_loss, preservation_weights, sample_edit_masks
from betweener.training.train import TrainConfig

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


@pytest.mark.parametrize("base", ["model", "random"])
def test_editing_training_from_an_inbetweening_model(tmp_path, sample_cache_with_validation, base):
    sk = MotionCache(sample_cache_with_validation, "train").skeleton
    inbetweener = tmp_path / "inbetweener.pt"
    save_checkpoint(inbetweener, _editor(sk, editing=False), sk, TrainConfig())
    cfg = _tiny_config(tmp_path, sample_cache_with_validation, base=base, base_model=str(inbetweener),
                       init=str(inbetweener))
    assert main(["train", "--config", str(cfg), "--quiet"]) == 0
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert state["model_config"]["editing"] and state["step"] == 6
    assert state["metrics"]["loss_bm"] >= 0 and state["metrics"]["base_l2p"] > 0


def test_an_editing_config_must_name_a_known_base():
    with pytest.raises(ValueError, match="base"):
        TrainConfig(base="mocap")
    assert TrainConfig(base="random").model.editing and not TrainConfig().model.editing


# ---- requests, the rig's editing mode and `betweener edit-motion` --------------------------------

WALK = "dataset-2_walk_normal_001.bvh"


def _take_request(rig_model, motion, start=10, frames=24, constraints=()):
    from betweener.formats.motion import Motion
    from betweener.rig.inference import request_from_motion

    req = request_from_motion(motion, start, frames)
    part = slice(start, start + frames)
    req["base_motion"] = Motion(motion.skeleton, motion.local_rotations[part], motion.root_positions[part],
                                motion.fps).to_json_dict()
    req["constraints"] = list(constraints)
    return req


@pytest.fixture(scope="module")
def walk_take(samples, model):
    from betweener.rig.session import Rig

    rig = Rig.new(model)
    return rig.takes[rig.import_take((samples[0].parent / WALK).read_text(), "walk")]


def test_a_request_with_a_base_motion_goes_to_the_editing_model(editing_model, model, walk_take):
    from betweener.rig.request import RequestError

    req = _take_request(editing_model, walk_take)
    a = np.asarray(editing_model(req)["positions"])
    other = json.loads(json.dumps(req))
    other["base_motion"]["rotations"][8] = other["base_motion"]["rotations"][16]  # another base motion
    b = np.asarray(editing_model(other)["positions"])
    assert np.abs(a - b).max() > 1e-3
    with pytest.raises(RequestError, match="base_motion: no editing model"):
        model(req)
    with pytest.raises(RequestError, match="base_motion: this is an editing model"):
        editing_model.editing_model({k: v for k, v in req.items() if k != "base_motion"})


@pytest.mark.parametrize("change, field", [
    (lambda b: b.update(rotations=b["rotations"][:-1]), "base_motion: rotations: expected 24 frames"),
    (lambda b: b.update(joints=b["joints"][::-1]), "base_motion: joints"),
    (lambda b: b["root_positions"][3].__setitem__(1, float("nan")), "base_motion: root_positions: every number"),
    (lambda b: b["rotations"][2].__setitem__(4, [0, 0, 0, 0]), "base_motion: rotations: zero quaternion"),
    (lambda b: b.pop("root_positions"), "base_motion: 'root_positions is missing'"),
])
def test_bad_base_motions_are_refused(editing_model, walk_take, change, field):
    from betweener.rig.request import RequestError

    req = _take_request(editing_model, walk_take)
    change(req["base_motion"])
    with pytest.raises(RequestError, match=field.replace("(", r"\(")):
        editing_model(req)


def test_editing_mode_keys_the_take_and_undoes_in_one_step(editing_model, samples, tmp_path):
    from betweener.rig.inference import Inbetweener
    from betweener.rig.request import RequestError
    from betweener.rig.session import KEY_EVERY, Rig

    rig = Rig.new(editing_model, 30)
    rig.set_constraint(10, "Hand_L", "position", [0.3, 1.2, 0.4])
    name = rig.import_take((samples[0].parent / WALK).read_text(), "walk")
    rig.edit_take(name)
    t = rig.takes[name].num_frames
    assert rig.frames == t and rig.editing == "walk" and not rig.shot.constraints
    assert rig.keyframe_frames() == sorted({*range(0, t, KEY_EVERY), t - 1})
    first, last = rig.windows()[1]
    req = rig.window_request(first, last)
    np.testing.assert_allclose(req["base_motion"]["root_positions"], rig.takes[name].root_positions[first:last + 1])
    with pytest.raises(RequestError, match="stop editing first"):
        rig.set_frames(40)
    rig.save(tmp_path / "p.json")
    again = Rig.load(editing_model, tmp_path / "p.json")
    assert again.editing == "walk" and again.keyframe_frames() == rig.keyframe_frames()
    np.testing.assert_allclose(again.shot.base[1].local_rotations, rig.shot.base[1].local_rotations)
    assert rig.undo() == "edit take walk"
    assert rig.frames == 30 and rig.editing is None and (10, "Hand_L", "position") in rig.shot.constraints
    rig.redo()
    rig.stop_editing()
    assert rig.editing is None and rig.frames == t
    with pytest.raises(RequestError, match="no editing model"):
        Rig.new(Inbetweener(editing_model.model, editing_model.skeleton), 30).edit_take("walk")


def _zero_editor(tmp_path, model):
    """Checkpoints of the tiny model and of an untrained editing model (it returns its base motion)."""
    sk = model.skeleton
    paths = tmp_path / "inbetweener.pt", tmp_path / "editor.pt"
    save_checkpoint(paths[0], model.model, sk, TrainConfig())
    editor = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8, editing=True), sk.parents, sk.feet)
    save_checkpoint(paths[1], editor, sk, TrainConfig(base="model", model=editor.cfg))
    return paths


def test_edit_motion_round_trips_a_sample_take(model, samples, tmp_path):
    from betweener.formats.motion import load_motion

    take = samples[0].parent / WALK
    original = load_motion(take)
    _, gpos = original.global_transforms()
    hand = original.skeleton.index("Hand_L")
    target = (gpos[40, hand] + np.array([0.0, 0.1, 0.05])).tolist()
    constraints = tmp_path / "c.json"
    constraints.write_text(json.dumps([{"frame": 40, "joint": "Hand_L", "position": target, "radius": 12},
                                       {"frame": 58, "joint": "Head", "position": gpos[58, 4].tolist()}]))
    inbetweener, editor = _zero_editor(tmp_path, model)
    out = tmp_path / "edited.bvh"
    assert main(["edit-motion", str(take), "--constraints", str(constraints), "-o", str(out),
                 "--checkpoint", str(inbetweener), "--editing-model", str(editor)]) == 0
    edited = load_motion(out)
    assert edited.num_frames == original.num_frames
    _, epos = edited.global_transforms()
    assert np.linalg.norm(epos[40, hand] - target) < 1e-3           # the edit is met
    assert np.abs(epos[100:] - gpos[100:]).max() < 1e-3              # far from it, the take itself
    assert np.abs(epos[40, hand] - gpos[40, hand]).max() > 0.09
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"frame": 40, "joint": "Hand_L"}]))
    assert main(["edit-motion", str(take), "--constraints", str(bad), "-o", str(tmp_path / "x.bvh"),
                 "--checkpoint", str(inbetweener), "--editing-model", str(editor)]) == 1
    assert not (tmp_path / "x.bvh").exists()
