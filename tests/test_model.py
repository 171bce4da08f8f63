import json
import os
import shutil
import subprocess
import sys

import pytest
import torch

from betweener.cli import main
from betweener.core.rotations import matrix_geodesic_distance, quaternion_to_matrix
from betweener.data.cache import MotionCache, WindowSampler
from betweener.models.features import initial_guess
from betweener.models.masks import keyframe_masks, sample_training_masks
from betweener.models.registry import architecture, lineage, load_checkpoint
from betweener.models.skel_betweener import (
    LossWeights,
    ModelConfig,
    SkelBetweener,
    inputs_from_windows,
    losses,
    spatial_neighbours,
)
from betweener.training.train import TrainConfig

TINY = ModelConfig(width=32, layers=2, heads=2, time_encoding=8, temporal_radius=1)


@pytest.fixture(scope="module")
def cache(sample_cache):
    return MotionCache(sample_cache, "train")


def _batch(cache, b=4, frames=12, seed=0, p=0.2):
    w = WindowSampler(cache, b, frames, frames, seed=seed).sample()
    masks = sample_training_masks(b, frames, 21, cache.skeleton.feet, p, torch.Generator().manual_seed(seed))
    return w, masks


def test_neighbour_table_on_a_tiny_skeleton():
    #   0 - 1 - 2
    #        \- 3
    adj = spatial_neighbours([-1, 0, 1, 1])
    expected = torch.tensor([[1, 1, 0, 0], [1, 1, 1, 1], [0, 1, 1, 0], [0, 1, 0, 1]], dtype=torch.bool)
    assert torch.equal(adj, expected)


def test_output_shapes_and_exact_keyframes(cache):
    sk = cache.skeleton
    model = SkelBetweener(TINY, sk.parents, sk.feet)
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.1)  # a model that changes things
    w, masks = _batch(cache)
    out = model(inputs_from_windows(w, masks))
    b, t, j = w.shape
    assert out.positions.shape == (b, t, j, 3) and out.fk_positions.shape == (b, t, j, 3)
    assert out.rotations.shape == out.local_rotations.shape == (b, t, j, 3, 3)
    assert out.root_positions.shape == (b, t, 3) and out.contacts.shape == (b, t, j)
    # keyframes come back as given; bones keep their lengths
    torch.testing.assert_close(out.fk_positions[:, [0, -1]], w.positions[:, [0, -1]], atol=1e-5, rtol=0)
    bone = (out.fk_positions[..., 1:, :] - out.fk_positions[..., list(sk.parents[1:]), :]).norm(dim=-1)
    torch.testing.assert_close(bone, w.offsets[:, None, 1:].norm(dim=-1).expand_as(bone), atol=1e-5, rtol=0)
    feet = list(sk.feet)
    others = [i for i in range(j) if i not in feet]
    assert (out.contacts[..., others] == 0).all() and ((out.contacts >= 0) & (out.contacts <= 1)).all()


def test_untrained_model_returns_the_interpolated_guess(cache):
    sk = cache.skeleton
    model = SkelBetweener(TINY, sk.parents, sk.feet)
    w, masks = _batch(cache)
    with torch.no_grad():
        out = model(inputs_from_windows(w, masks))
    pos, rot, con = initial_guess(w.positions, w.rotations, w.contacts, masks, sk.feet)
    torch.testing.assert_close(out.positions, pos)
    assert float(matrix_geodesic_distance(out.rotations.double(), quaternion_to_matrix(rot).double()).max()) < 1e-3


def test_constrained_states_are_reinjected_at_every_layer(cache):
    sk = cache.skeleton
    model = SkelBetweener(TINY, sk.parents, sk.feet)
    w, masks = _batch(cache, p=0.3)
    seen, encoded = [], {}

    def keep_state(module, args, out):
        encoded["state"] = out[1]

    def keep_layer(module, args, out):
        seen.append((args[1], out))

    model.encoder.register_forward_hook(keep_state)
    for layer in model.layers:
        layer.register_forward_hook(keep_layer)
    model(inputs_from_windows(w, masks))
    constrained = masks.position | masks.rotation
    assert constrained.any() and (~constrained).any()
    for layer_input, layer_output in seen:
        torch.testing.assert_close(layer_input[constrained], encoded["state"][constrained])
    # while the free nodes do change from layer to layer
    assert not torch.allclose(seen[1][0][~constrained], encoded["state"][~constrained])


def test_losses_on_hand_cases(cache):
    sk = cache.skeleton
    model = SkelBetweener(TINY, sk.parents, sk.feet)
    w, masks = _batch(cache)
    out = model(inputs_from_windows(w, masks))
    # a perfect prediction: every term vanishes (up to the geodesic clamp), except the foot-velocity term
    perfect = type(out)(w.positions, quaternion_to_matrix(w.rotations), w.contacts, quaternion_to_matrix(w.local_rotations),
                        w.root_positions, w.positions, quaternion_to_matrix(w.rotations))
    terms = losses(perfect, w, masks, sk.feet, LossWeights())
    for name in ("pos", "fk_pos", "ik", "contact"):
        assert float(terms[name]) < 1e-6, name
    assert float(terms["rot"]) < 2e-3 and float(terms["fk"]) < 1e-3
    # every position 3-4-0 cm off: L2 distance 5 cm
    shifted = type(out)(w.positions + torch.tensor([0.03, 0.04, 0.0]), *list(vars(perfect).values())[1:])
    terms = losses(shifted, w, masks, sk.feet, LossWeights())
    assert float(terms["pos"]) == pytest.approx(0.05, abs=1e-6)
    assert float(terms["ik"]) < 1e-6  # the handles are measured on the motion, not the decoder's positions
    moved = type(out)(*list(vars(perfect).values())[:5], w.positions + torch.tensor([0.03, 0.04, 0.0]),
                      perfect.fk_rotations)
    terms = losses(moved, w, masks, sk.feet, LossWeights())
    assert float(terms["fk_pos"]) == pytest.approx(0.05, abs=1e-6)
    assert float(terms["ik"]) == pytest.approx(0.05, abs=1e-6)
    assert float(terms["smooth"]) < 1e-6  # a constant offset does not accelerate
    # every joint jitters by +-1 cm along x from frame to frame: accelerations of 4 cm inside
    sign = (-1.0) ** torch.arange(w.shape[1]).view(1, -1, 1, 1)
    jitter = type(out)(*list(vars(perfect).values())[:5], w.positions + 0.01 * sign * torch.tensor([1.0, 0, 0]),
                       perfect.fk_rotations)
    assert float(losses(jitter, w, masks, sk.feet, LossWeights())["smooth"]) == pytest.approx(0.04, rel=1e-4)
    # contact: predicted 1 on a foot that moves 2 cm per frame, truth 0 everywhere
    moving = w.positions[:, :1].expand_as(w.positions).clone()  # a still pose ...
    moving[:, :, list(sk.feet), 0] += torch.arange(w.shape[1]).view(1, -1, 1) * 0.02  # ... but the feet glide
    c = torch.zeros_like(w.contacts)
    c[..., list(sk.feet)] = 1.0
    w0 = type(w)(w.local_rotations, w.root_positions, w.positions, w.rotations, torch.zeros_like(w.contacts), w.offsets)
    hand = type(out)(w.positions, perfect.rotations, c, perfect.local_rotations, w.root_positions, moving, perfect.fk_rotations)
    terms = losses(hand, w0, masks, sk.feet, LossWeights())
    assert float(terms["contact"]) == pytest.approx(1.0)
    assert float(terms["foot_vel"]) == pytest.approx(0.02, abs=1e-4)


def test_off_motion_training_constraints_move_only_sparse_entries_and_aim_the_handles(cache):
    from betweener.models.skel_betweener import constrained_inputs
    from betweener.training.train import off_motion_constraints

    sk = cache.skeleton
    w, masks = _batch(cache, b=8)
    true_rot = quaternion_to_matrix(w.rotations)
    pos, rot = off_motion_constraints(w, masks, 0.0, torch.Generator().manual_seed(1))
    assert torch.equal(pos, w.positions) and torch.allclose(rot, true_rot)
    pos, rot = off_motion_constraints(w, masks, 1.0, torch.Generator().manual_seed(1))
    sparse = masks.constrained()
    offset = (pos - w.positions).norm(dim=-1)                                  # (B, T, J)
    assert float(offset[~sparse.position].max()) == 0.0                          # keyframes and the rest: the truth
    assert 0.0 < float(offset[sparse.position].max()) <= 0.28 + 1e-6
    assert torch.equal(rot[~sparse.rotation], true_rot[~sparse.rotation])
    assert float(matrix_geodesic_distance(rot, true_rot)[sparse.rotation].max()) <= 0.5 + 1e-3
    inputs = constrained_inputs(w, masks, pos, rot)
    assert torch.equal(inputs.positions[:, [0, -1]], w.positions[:, [0, -1]])
    assert torch.allclose(quaternion_to_matrix(inputs.rotations), rot, atol=1e-5)
    # a motion that meets the moved constraints has no handle loss, one on the truth has
    meets = type(SkelBetweener(TINY, sk.parents, sk.feet)(inputs))(
        w.positions, true_rot, w.contacts, quaternion_to_matrix(w.local_rotations), w.root_positions, pos, rot)
    assert float(losses(meets, w, masks, sk.feet, LossWeights(), (pos, rot))["ik"]) < 1e-6
    assert float(losses(meets, w, masks, sk.feet, LossWeights())["ik"]) > 0.05


def test_a_few_training_steps_lower_the_loss(cache):
    torch.manual_seed(0)
    sk = cache.skeleton
    model = SkelBetweener(TINY, sk.parents, sk.feet)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    w, masks = _batch(cache, b=4, frames=12)
    first = None
    for _ in range(60):  # the smoothed corrections start slower than free ones (30 steps: 0.99 against 0.88)
        loss = losses(model(inputs_from_windows(w, masks)), w, masks, sk.feet, LossWeights())["total"]
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.95 * first


def _tiny_config(tmp_path, sample_cache, **kw):
    cfg = {"data": str(sample_cache), "out": str(tmp_path / "run"), "batch_size": 4, "steps": 6,
           "eval_every": 3, "eval_windows": 8, "warmup_steps": 2, "threads": 1,
           "model": {"width": 32, "layers": 2, "heads": 2, "time_encoding": 8, "temporal_radius": 1}, **kw}
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(cfg))
    return path


def test_train_resume_and_release(tmp_path, sample_cache_with_validation):
    cfg = _tiny_config(tmp_path, sample_cache_with_validation)
    assert main(["train", "--config", str(cfg), "--max-steps", "3", "--quiet"]) == 0
    run = tmp_path / "run"
    state = load_checkpoint(run / "last.pt")
    assert state["step"] == 3 and "optimizer" in state and state["windows_seen"] == 12
    assert (run / "log.csv").exists() and (run / "training_curve.png").exists() and (run / "best.pt").exists()
    assert 0 < state["metrics"]["val_keyframes_l2p"] < 1  # the keyframes-only figure is validated too
    release = tmp_path / "models" / "m.pt"
    assert main(["train", "--resume", str(run / "last.pt"), "--release", str(release), "--keep-steps", "--quiet"]) == 0
    state = load_checkpoint(run / "last.pt")
    assert state["step"] == 6 and state["windows_seen"] == 24
    # --keep-steps: each validated step of this run kept as a release candidate
    assert [p.name for p in sorted((run / "steps").iterdir())] == ["step_6.pt"]
    assert load_checkpoint(run / "steps" / "step_6.pt")["step"] == 6
    assert len((run / "log.csv").read_text().splitlines()) == 3  # header + steps 3 and 6
    if release.exists():  # written when validation improved
        assert load_checkpoint(release)["step"] in (3, 6)
    # the released file resumed into a fresh run folder keeps its whole history in the log
    release.parent.mkdir(exist_ok=True)
    shutil.copyfile(run / "last.pt", release)
    shutil.copyfile(run / "log.csv", release.with_suffix(".log.csv"))
    assert main(["train", "--resume", str(release), "--out", str(tmp_path / "fresh"), "--steps", "9", "--quiet"]) == 0
    steps = [line.split(",")[0] for line in (tmp_path / "fresh" / "log.csv").read_text().splitlines()[1:]]
    assert steps == ["3", "6", "9"]
    if load_checkpoint(release)["step"] == 9:  # released again: its log is the whole one
        assert len(release.with_suffix(".log.csv").read_text().splitlines()) == 4


def test_a_run_started_from_another_counts_its_training_on_from_it(tmp_path, sample_cache_with_validation):
    """lineage: a run from another's weights (TrainConfig.init) counts its own steps from 0, and its
    checkpoints carry the training before it, through a resume too."""
    first = _tiny_config(tmp_path, sample_cache_with_validation, steps=3)
    assert main(["train", "--config", str(first), "--quiet"]) == 0
    base = load_checkpoint(tmp_path / "run" / "last.pt")
    assert lineage(base) == {"steps": 3, "windows_seen": 12, "train_seconds": base["train_seconds"]}
    (tmp_path / "b").mkdir()
    second = _tiny_config(tmp_path / "b", sample_cache_with_validation, init=str(tmp_path / "run" / "last.pt"))
    assert main(["train", "--config", str(second), "--max-steps", "3", "--quiet"]) == 0
    assert main(["train", "--resume", str(tmp_path / "b" / "run" / "last.pt"), "--quiet"]) == 0
    state = load_checkpoint(tmp_path / "b" / "run" / "last.pt")
    assert state["step"] == 6 and lineage(state)["steps"] == 9 and lineage(state)["windows_seen"] == 36
    assert lineage(state)["train_seconds"] == base["train_seconds"] + state["train_seconds"]


def test_resuming_a_checkpoint_behind_its_run_says_so_and_keeps_one_row_per_step(tmp_path, capsys,
                                                                                   sample_cache_with_validation):
    cfg = _tiny_config(tmp_path, sample_cache_with_validation)
    assert main(["train", "--config", str(cfg), "--keep-steps", "--quiet"]) == 0      # steps 3 and 6
    run = tmp_path / "run"
    capsys.readouterr()
    assert main(["train", "--resume", str(run / "steps" / "step_3.pt"), "--out", str(run), "--quiet"]) == 0
    said = capsys.readouterr()
    assert "is at step 6, ahead of" in said.out + said.err
    steps = [line.split(",")[0] for line in (run / "log.csv").read_text().splitlines()[1:]]
    assert steps == ["3", "6"]                                                        # replayed, not repeated


def test_resumed_training_matches_an_uninterrupted_run(tmp_path, sample_cache_with_validation):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = _tiny_config(tmp_path / "a", sample_cache_with_validation)
    b = _tiny_config(tmp_path / "b", sample_cache_with_validation)
    assert main(["train", "--config", str(a), "--quiet"]) == 0
    assert main(["train", "--config", str(b), "--max-steps", "3", "--quiet"]) == 0
    assert main(["train", "--resume", str(tmp_path / "b" / "run" / "last.pt"), "--quiet"]) == 0
    ca, cb = (load_checkpoint(tmp_path / x / "run" / "last.pt") for x in "ab")
    for name in ("model", "raw_model"):  # the weights' average, and the weights training goes on from
        for k in ca[name]:
            torch.testing.assert_close(ca[name][k], cb[name][k], atol=1e-5, rtol=1e-4)
    moved = [k for k in ca["model"] if not torch.equal(ca["model"][k], ca["raw_model"][k])]
    assert moved  # what ships is the average, not the last step's weights


def test_a_checkpoint_from_before_the_average_resumes_as_it_ran(tmp_path, sample_cache_with_validation):
    cfg = _tiny_config(tmp_path, sample_cache_with_validation, ema=0.0, steps=3)
    assert main(["train", "--config", str(cfg), "--quiet"]) == 0
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert "raw_model" not in state  # no average: the trained weights are what ships
    old = {k: v for k, v in state["train_config"].items() if k not in ("ema", "keyframes_only")}
    before = TrainConfig.from_dict(old, checkpoint=True)
    assert before.ema == 0.0 and before.keyframes_only == 0.0
    fresh = TrainConfig.from_dict(old)  # a new run averages and shows some windows their keyframes alone
    assert fresh.ema > 0.99 and fresh.keyframes_only > 0


def test_data_parallel_training_with_two_gloo_processes(tmp_path, sample_cache_with_validation):
    cfg = _tiny_config(tmp_path, sample_cache_with_validation, steps=2, eval_every=2)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29531",
                             "-m", "betweener", "train", "--config", str(cfg), "--quiet"],
                            capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 0, result.stderr[-2000:]
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert state["step"] == 2 and state["windows_seen"] == 2 * 4 * 2  # both processes' windows counted


def test_three_part_projection_equals_the_linear_map_of_node_emb():
    from betweener.models.skel_betweener import JointEncoder

    enc = JointEncoder(TINY, 5)
    x, known = torch.randn(2, 7, 5, 10), (torch.rand(2, 7, 5, 3) < 0.5).float()
    emb, _ = enc(x, torch.randn(2, 7, 5, 3), known, torch.tensor([1.0, 3.5]))
    linear = torch.nn.Linear(TINY.width, 16)
    assert emb.full().shape == (2, 7, 5, TINY.width)
    torch.testing.assert_close(emb.project(linear), linear(emb.full()), atol=1e-5, rtol=1e-5)


def test_reach_is_the_gap_between_guessed_positions_and_orientations(cache):
    sk = cache.skeleton
    model = SkelBetweener(TINY, sk.parents, sk.feet)
    w = WindowSampler(cache, 2, 12, 12, seed=3).sample()
    masks = keyframe_masks(2, 12, 21)
    hand = sk.index("Hand_L")
    masks.position[:, 6, hand] = True
    from betweener.models.features import initial_guess

    pos0, rot0, _ = initial_guess(w.positions, w.rotations, w.contacts, masks, sk.feet)
    reach = model._reach(pos0, rot0, w.offsets)
    assert reach[:, [0, -1]].abs().max() < 1e-4  # keyframes: positions and orientations agree
    assert reach[:, 6, 0].abs().max() < 1e-6  # the root is where it is
    # the constrained hand sits at the constraint, the slerped arm does not reach it
    assert float(reach[:, 6, hand].norm(dim=-1).min()) > 1e-3


def test_short_and_long_windows(cache):
    sk = cache.skeleton
    model = SkelBetweener(ModelConfig(width=32, layers=2, heads=2, time_encoding=8, temporal_radius=2),
                          sk.parents, sk.feet)
    for frames in (2, 3, 40):
        w = WindowSampler(cache, 2, frames, frames, seed=1).sample()
        out = model(inputs_from_windows(w, keyframe_masks(2, frames, 21)))
        assert out.fk_positions.shape == (2, frames, 21, 3) and torch.isfinite(out.fk_positions).all()


def test_a_new_selection_criterion_on_resume_starts_from_the_checkpoints_own_figures(tmp_path, sample_cache_with_validation):
    from betweener.training.train import selection_score

    cfg = _tiny_config(tmp_path, sample_cache_with_validation, steps=3)
    assert main(["train", "--config", str(cfg), "--quiet"]) == 0
    first = load_checkpoint(tmp_path / "run" / "last.pt")
    assert first["best_val_l2p"] == first["metrics"]["val_l2p"]
    weighted = _tiny_config(tmp_path, sample_cache_with_validation, steps=3, select_ood_weight=1.0)
    assert main(["train", "--config", str(weighted), "--resume", str(tmp_path / "run" / "last.pt"),
                 "--steps", "6", "--quiet"]) == 0
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    cfg6 = TrainConfig.from_dict(state["train_config"], checkpoint=True)
    scores = [selection_score(cfg6, first["metrics"]), selection_score(cfg6, state["metrics"])]
    assert state["best_val_l2p"] == min(scores) and scores[0] > first["metrics"]["val_l2p"]


def test_smoother_is_the_least_acceleration_solve_with_fixed_ends():
    from betweener.models.skel_betweener import dirichlet_smoother

    for t, strength in ((3, 1.0), (17, 2.0), (30, 16.0)):
        s = dirichlet_smoother(t, strength).double()
        d2 = torch.zeros(t - 2, t, dtype=torch.float64)
        for i in range(t - 2):
            d2[i, i:i + 3] = torch.tensor([1.0, -2.0, 1.0], dtype=torch.float64)
        inner = torch.eye(t, dtype=torch.float64)[1:-1]                       # the frames free to move
        a = inner @ (torch.eye(t, dtype=torch.float64) + strength * d2.T @ d2) @ inner.T
        torch.testing.assert_close(s, inner.T @ torch.linalg.solve(a, inner), atol=1e-5, rtol=0)
        assert s[0].abs().max() == 0 and s[-1].abs().max() == 0               # zero at the keyframes
    assert dirichlet_smoother(2, 1.0).abs().max() == 0


def test_a_checkpoint_from_before_the_new_options_loads_as_it_was_built(cache):
    from betweener.models.skel_betweener import LEGACY

    old = {"width": 32, "layers": 2, "heads": 2, "ffn_mult": 2, "time_encoding": 8, "temporal_radius": 1,
           "editing": False}
    cfg = architecture("skel-betweener").config(old, checkpoint=True)
    assert all(getattr(cfg, k) == v for k, v in LEGACY.items())
    legacy = TrainConfig.from_dict({"model": old, "loss": {"position": 4.0}, "strided": 0.3}, checkpoint=True)
    assert legacy.loss.velocity == 0.0 and legacy.strided == 0.0  # no stride input: no coarse windows


@pytest.mark.parametrize("pool_first", [False, True])
def test_new_parts_start_as_the_old_model_did(cache, pool_first):
    """Warm start (train.load_weights): with the smoother off, pose context (either form) and stride
    input added at zero give the old model's output exactly."""
    from betweener.models.registry import load_weights
    from betweener.models.skel_betweener import LEGACY

    torch.manual_seed(0)
    old = SkelBetweener(ModelConfig(**{**TINY.__dict__, **LEGACY}), cache.skeleton.parents, cache.skeleton.feet)
    torch.nn.init.normal_(old.decoder.net[-1].weight, std=0.05)
    new = SkelBetweener(ModelConfig(**{**TINY.__dict__, "smooth_output": 0.0, "pose_pool_first": pool_first}),
                        cache.skeleton.parents, cache.skeleton.feet)
    fresh = load_weights(new, old.state_dict())
    assert "encoder.state.0.weight" in fresh and any(".pose." in n for n in fresh)
    w, masks = _batch(cache)
    with torch.no_grad():
        torch.testing.assert_close(new.eval()(inputs_from_windows(w, masks)).fk_positions,
                                   old.eval()(inputs_from_windows(w, masks)).fk_positions)


def test_the_pooled_first_pose_summary_reads_only_the_frames_mean_node():
    """pose_pool_first maps the mean of a frame's nodes, where the per-node form maps every node
    first: states moved with the same mean per frame give the same summary in the one, not the other."""
    from betweener.models.skel_betweener import PoseContext

    torch.manual_seed(0)
    pooled = PoseContext(TINY)
    torch.nn.init.normal_(pooled.spread.weight)  # it starts at zero
    per_node = PoseContext(ModelConfig(**{**TINY.__dict__, "pose_pool_first": False}))
    per_node.load_state_dict(pooled.state_dict())
    state = torch.randn(2, 5, 21, TINY.width)                                   # (B, T, J, h)
    moved = state + torch.randn_like(state)
    moved = moved - moved.mean(dim=2, keepdim=True) + state.mean(dim=2, keepdim=True)
    assert pooled(state).shape == (2, 5, 1, TINY.width)
    torch.testing.assert_close(pooled(moved), pooled(state))
    assert (per_node(moved) - per_node(state)).abs().max() > 1e-3


def test_strided_windows_hold_every_sth_frame_and_the_model_takes_them(cache):
    from betweener.data.windows import sample_frames

    sampler = WindowSampler(cache, 3, 10, 12, seed=0, strided=1.0, max_stride=4.0)
    w = sampler.sample()
    assert 1.5 <= w.stride <= 4.0
    frames = sample_frames(w.shape[1], w.stride)
    assert frames[0] == 0 and (frames[1:] - frames[:-1]).min() >= 1
    start = int(cache.window_starts(2)[0])
    raw = cache.windows(torch.tensor([start]), w.shape[1], stride=w.stride)
    direct = cache.local_rotations[start + frames]
    torch.testing.assert_close(raw.local_rotations[0, :, 1:], direct[:, 1:])  # below the root: not canonicalised
    model = SkelBetweener(TINY, cache.skeleton.parents, cache.skeleton.feet)
    masks = sample_training_masks(3, w.shape[1], 21, cache.skeleton.feet, 0.1, torch.Generator().manual_seed(0))
    out = model(inputs_from_windows(w, masks))
    assert out.fk_positions.shape == w.positions.shape


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path):
    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'ran'}",))

    bad = tmp_path / "bad.pt"
    torch.save({"format": "betweener.checkpoint/1", "model": Payload()}, bad)
    with pytest.raises(ValueError, match="not a betweener checkpoint"):
        load_checkpoint(bad)
    assert not (tmp_path / "ran").exists()


@pytest.mark.parametrize("radius", [1, 2])
def test_skeletal_attention_equals_masked_attention_over_every_node(radius):
    # eq. 4 as written: each node (t, j) attends over all T * J nodes, masked to its neighbours (itself,
    # its parent and children at frame t, its own joint at frames t-r .. t+r); the module's per-frame
    # blocks and aligned frame slices must be that, also at the window's ends
    from betweener.models.skel_betweener import JointEncoder, SkeletalAttention

    torch.manual_seed(0)
    parents = [-1, 0, 1, 1, 3]
    cfg = ModelConfig(width=32, layers=1, heads=2, time_encoding=8, temporal_radius=radius)
    t, j, h, nh = 6, len(parents), cfg.width, cfg.heads
    emb, state = JointEncoder(cfg, j)(torch.randn(2, t, j, 10), torch.randn(2, t, j, 3),
                                      (torch.rand(2, t, j, 3) < 0.5).float(), torch.tensor([1.0, 2.0]))
    attention = SkeletalAttention(cfg)
    bias = torch.zeros(j, j).masked_fill(~spatial_neighbours(parents), float("-inf"))
    got = attention(emb, state, bias)

    frame, joint = torch.arange(t).repeat_interleave(j), torch.arange(j).repeat(t)    # node n = (frame, joint)
    same_frame = (frame[:, None] == frame[None]) & spatial_neighbours(parents)[joint[:, None], joint[None]]
    near = (joint[:, None] == joint[None]) & ((frame[:, None] - frame[None]).abs() <= radius)
    allowed = same_frame | near                                                        # (T J, T J)
    qk = emb.project(attention.qk).reshape(2, t * j, 2, nh, h // nh).permute(2, 0, 3, 1, 4)  # (2, B, H, TJ, d)
    v = attention.value(state).reshape(2, t * j, nh, h // nh).transpose(1, 2)                # (B, H, TJ, d)
    scores = (qk[0] @ qk[1].transpose(-1, -2)) * (h // nh) ** -0.5
    mixed = scores.masked_fill(~allowed, float("-inf")).softmax(-1) @ v                      # (B, H, TJ, d)
    expected = attention.out(mixed.transpose(1, 2).reshape(2, t, j, h))
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
