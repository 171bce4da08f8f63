import torch

from betweener.data.cache import MotionCache, WindowSampler
from betweener.models.masks import sample_training_masks
from betweener.models.skel_betweener import inputs_from_windows
from betweener.models.twostage import TwoStage, TwoStageConfig, TwoStageLossWeights, twostage_losses

TINY = TwoStageConfig(width=32, layers=1, heads=2, max_distance=8)


def _batch(sample_cache, b=4, frames=12, seed=0):
    cache = MotionCache(sample_cache, "train")
    w = WindowSampler(cache, b, frames, frames, seed=seed).sample()
    masks = sample_training_masks(b, frames, 21, cache.skeleton.feet, 0.2, torch.Generator().manual_seed(seed))
    return cache.skeleton, w, masks


def test_shapes_exact_keyframes_and_the_untrained_model_keeps_the_guess(sample_cache):
    sk, w, masks = _batch(sample_cache)
    model = TwoStage(TINY, sk.parents, sk.feet)
    ctx, out = model(inputs_from_windows(w, masks), with_context=True)
    assert out.fk_positions.shape == w.positions.shape and out.local_rotations.shape == (4, 12, 21, 3, 3)
    assert torch.allclose(out.fk_positions[:, [0, -1]], w.positions[:, [0, -1]], atol=1e-4)
    # zero-initialised heads: both stages return the guess's local rotations unchanged
    assert torch.allclose(out.local_rotations, ctx.local_rotations, atol=1e-6)
    assert float(out.contacts[..., [j for j in range(21) if j not in sk.feet]].abs().max()) == 0.0


def test_a_moved_constraint_changes_the_motion_at_other_frames(sample_cache):
    sk, w, masks = _batch(sample_cache)
    torch.manual_seed(0)
    model = TwoStage(TINY, sk.parents, sk.feet)
    for stage in (model.context, model.detail):
        torch.nn.init.normal_(stage.head[-1].weight, std=0.1)
    inputs = inputs_from_windows(w, masks)
    base = model(inputs).fk_positions
    moved = inputs_from_windows(w, masks)
    moved.positions = moved.positions.clone()
    moved.positions[:, 5] += 0.3          # frame 5's position constraints move ...
    changed = (model(moved).fk_positions - base).norm(dim=-1).amax(dim=(0, 2))    # (T,)
    assert float(changed[1]) > 1e-4       # ... and frame 1 responds: one token per frame, global attention


def test_a_few_training_steps_lower_the_twostage_loss(sample_cache):
    sk, w, masks = _batch(sample_cache, b=8)
    torch.manual_seed(0)
    model = TwoStage(TINY, sk.parents, sk.feet)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    inputs = inputs_from_windows(w, masks)
    first = None
    for _ in range(30):
        terms = twostage_losses(model(inputs, with_context=True), w, sk.feet, TwoStageLossWeights())
        first = first if first is not None else float(terms["total"])
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
    assert float(twostage_losses(model(inputs, with_context=True), w, sk.feet, TwoStageLossWeights())["total"]) < 0.8 * first


def test_twostage_trains_resumes_and_loads_through_the_common_loop(tmp_path, sample_cache_with_validation):
    from betweener.models.registry import load_model
    from betweener.training.train import TrainConfig, train

    cfg = TrainConfig.from_dict({"arch": "twostage", "data": str(sample_cache_with_validation),
                                 "out": str(tmp_path / "run"), "model": {"width": 32, "layers": 1, "heads": 2},
                                 "batch_size": 4, "steps": 4, "warmup_steps": 1, "eval_every": 2,
                                 "eval_windows": 8, "ood_fraction": 0.0, "bf16": False})
    last = train(cfg, progress=False)
    assert last["step"] == 4 and last["val_loss"] > 0 and last["val_l2p"] > 0
    model, _, state = load_model(tmp_path / "run" / "last.pt")
    assert isinstance(model, TwoStage) and state["arch"] == "twostage"
