import math

import pytest
import torch

from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import BASELINES, evaluate, markdown_table, slerp_fk
from betweener.models.masks import keyframe_masks
from betweener.models.registry import DEFAULT_CHECKPOINT
from betweener.models.skel_betweener import ModelConfig, SkelBetweener


def test_slerp_fk_keeps_the_keyframes_and_bone_lengths(sample_cache):
    cache = MotionCache(sample_cache, "train")
    from betweener.data.cache import WindowSampler

    w = WindowSampler(cache, 3, 12, 12, seed=0).sample()
    pos, rot = slerp_fk(w, keyframe_masks(3, 12, cache.skeleton.num_joints), cache.skeleton.parents)
    assert torch.allclose(pos[:, [0, -1]], w.positions[:, [0, -1]], atol=1e-4)
    bones = [(j, p) for j, p in enumerate(cache.skeleton.parents) if p >= 0]
    lengths = torch.stack([(pos[..., j, :] - pos[..., p, :]).norm(dim=-1) for j, p in bones], -1)
    assert torch.allclose(lengths, lengths[:, :1].expand_as(lengths), atol=1e-5)


def test_evaluate_reports_tables_per_joint_and_per_length_and_figures(sample_cache, tmp_path):
    cache = MotionCache(sample_cache, "train")
    sk = cache.skeleton
    torch.manual_seed(0)
    model = SkelBetweener(ModelConfig(width=16, layers=1, heads=2, time_encoding=8), sk.parents, sk.feet).eval()
    report = evaluate({"tiny": model}, cache, windows=40, seed=3, progress=False)
    res = report["results"]
    assert set(res) == {"in-distribution", "ratio-0", "ood", "ratio-10", "ratio-15", "ratio-20"}
    assert list(res["ood"]) == [*BASELINES, "tiny", "tiny (network)"]
    # interpolation passes through every constraint; the untrained network returns the guess
    assert res["in-distribution"]["interpolation"]["constraint_l2p"] < 1e-6
    assert math.isclose(res["ratio-0"]["tiny (network)"]["l2p"], res["ratio-0"]["interpolation"]["l2p"],
                        rel_tol=0.05)
    # as inbetween returns it, planted feet are held: they slide less than the network's own
    assert res["ratio-0"]["tiny"]["foot_skating"] < res["ratio-0"]["tiny (network)"]["foot_skating"]
    assert math.isnan(res["ratio-0"]["tiny"]["constraint_l2p"])
    assert res["ood"]["interpolation"]["foot_skating"] >= 0 and res["ood"]["tiny"]["npss"] >= 0
    # more constraints, less motion error
    assert res["ratio-20"]["interpolation"]["l2p"] < res["ratio-0"]["interpolation"]["l2p"]
    assert set(report["per_joint"]["tiny"]) == set(sk.joints)
    assert all(10 <= int(f) <= 30 for f in report["by_length"]["tiny"])
    # the same seed draws the same windows and constraints whichever protocols run
    alone = evaluate({"tiny": model}, cache, windows=40, seed=3, protocols=("ood",), progress=False)
    assert alone["results"]["ood"] == res["ood"]
    table = markdown_table(report)
    assert "**Table 2.**" in table and "| ood | Constraint L2P |" in table and "per joint" in table
    from betweener.evaluation.figures import write_figures

    paths = write_figures(report, {"tiny": model}, cache, tmp_path / "figures", exact=True)
    assert [p.name for p in paths] == ["constraint_ratio.png", "window_length.png", "trajectories.png",
                                       "smoothness.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 10_000 for p in paths)


def test_long_windows_are_measured_per_bucket_with_the_truths_references(sample_cache):
    from betweener.evaluation.evaluate import LONG_BUCKETS, long_tables

    cache = MotionCache(sample_cache, "train")
    sk = cache.skeleton
    torch.manual_seed(0)
    model = SkelBetweener(ModelConfig(width=16, layers=1, heads=2, time_encoding=8), sk.parents, sk.feet).eval()
    report = evaluate({"tiny": model}, cache, windows=10, seed=3, protocols=("in-distribution",), progress=False,
                      long_windows=10, exact=True)
    long = report["long"]
    assert list(long) == [f"{lo}-{hi}" for lo, hi in LONG_BUCKETS]
    for (lo, hi), b in zip(LONG_BUCKETS, long.values()):
        assert b["windows"] == 10 and b["truth"]["jerk"] > 0
        assert set(b["results"]) == {"in-distribution", "ratio-0"}
        assert set(b["results"]["ratio-0"]) == {"interpolation", "slerp-fk", "tiny"}       # no exact rows there
        inside = b["results"]["in-distribution"]
        assert inside["tiny"]["constraint_l2p"] > 0.01 > inside["tiny + exact"]["constraint_l2p"]
        assert all(int(f) <= hi for f in b["by_length"]["tiny"])
    assert any("121-240 frames" in line for line in long_tables(long))


def test_exact_rows_meet_the_constraints_on_the_same_windows(sample_cache):
    cache = MotionCache(sample_cache, "train")
    sk = cache.skeleton
    torch.manual_seed(0)
    model = SkelBetweener(ModelConfig(width=16, layers=1, heads=2, time_encoding=8), sk.parents, sk.feet).eval()
    report = evaluate({"tiny": model}, cache, windows=20, seed=3, protocols=("in-distribution", "ratio-10"),
                      progress=False, exact=True)
    assert list(report["results"]["ratio-10"]) == [*BASELINES, "tiny", "tiny (network)"]  # no exact rows
    assert "| tiny + exact |" not in markdown_table(report).split("**Table 2.**")[1].split("**Stability")[0]
    res = report["results"]["in-distribution"]
    assert list(res) == [*BASELINES, "tiny", "tiny (network)", "tiny + exact"]
    assert res["tiny"]["constraint_l2p"] > 0.01 > res["tiny + exact"]["constraint_l2p"]
    assert res["tiny + exact"]["constraint_geor"] < 0.01
    assert set(report["stability"]) == {"tiny", "tiny + exact"}
    assert all(v >= 0 for v in report["stability"].values())


def test_stability_error_is_zero_for_a_model_that_ignores_constraints_only(sample_cache):
    from betweener.evaluation.evaluate import fixed_windows, stability_errors

    cache = MotionCache(sample_cache, "train")
    sk = cache.skeleton
    torch.manual_seed(0)
    model = SkelBetweener(ModelConfig(width=16, layers=1, heads=2, time_encoding=8), sk.parents, sk.feet).eval()
    batches = fixed_windows(cache, 10, seed=1, batch=5)
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.05)
    assert stability_errors({"random": model}, batches, sk, seed=1)["random"] > 0  # a network moves
    # a constant model: positions that never depend on the constraints
    class Still(torch.nn.Module):
        def forward(self, inputs):
            out = model(inputs)
            out.fk_positions = inputs.root_positions[:, :1, None].expand_as(out.fk_positions).clone()
            return out
    assert stability_errors({"still": Still()}, batches, sk, seed=1)["still"] == 0.0


def test_splice_tables_replaces_only_the_marked_part(tmp_path):
    from betweener.evaluation.evaluate import TABLES_BEGIN, TABLES_END, splice_tables

    report = {"split": "test", "windows": 2, "seed": 0, "per_joint": {}, "by_length": {},
              "results": {"in-distribution": {"interpolation": {"l2p": 0.5, "geor": 0.25, "constraint_l2p": 0.0,
                                                                "constraint_geor": 0.0, "foot_skating": 1.0,
                                                                "npss": 0.1}}}}
    doc = tmp_path / "results.md"
    doc.write_text(f"# Results\nwords before\n{TABLES_BEGIN}\nold table\n{TABLES_END}\nwords after\n")
    splice_tables(report, doc)
    splice_tables(report, doc)  # idempotent
    text = doc.read_text()
    assert text.startswith("# Results\nwords before\n") and text.endswith("words after\n")
    assert "old table" not in text and text.count("| in-distribution | Motion L2P | 0.5000 |") == 1


def test_every_method_sees_the_same_windows_and_constraints(sample_cache):
    """A second copy of a model scores exactly as the first, and the baselines score the same
    whichever models run beside them: windows and constraints do not depend on the methods."""
    cache = MotionCache(sample_cache, "train")
    sk = cache.skeleton
    torch.manual_seed(0)
    model = SkelBetweener(ModelConfig(width=16, layers=1, heads=2, time_encoding=8), sk.parents, sk.feet).eval()
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.05)
    kwargs = dict(windows=20, seed=5, protocols=("in-distribution", "ood"), progress=False)
    alone = evaluate({}, cache, **kwargs)["results"]
    both = evaluate({"a": model, "b": model}, cache, **kwargs)["results"]
    for name in kwargs["protocols"]:
        assert both[name]["a"] == both[name]["b"]
        for baseline in BASELINES:
            assert both[name][baseline] == alone[name][baseline]


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no bundled model")
@pytest.mark.parametrize("name", ["in-distribution", "ood"])
def test_eval_batched_rows_are_the_motion_inbetween_returns(sample_cache, name):
    """`betweener eval` makes its returned and "+ exact" rows in batches, apart from Inbetweener.run;
    both must be the same motion (session 17's first test run was not: the eval missed a change to
    the returned path), here within a millimetre on sample windows with either protocol's constraints."""
    from betweener.core.rotations import quaternion_to_matrix
    from betweener.data.cache import MotionCache
    from betweener.evaluation.evaluate import _predictions, fixed_windows, product_motion
    from betweener.evaluation.protocols import protocol, sample_eval_constraints
    from betweener.rig.inference import Inbetweener

    rig = Inbetweener.load(backend="torch")
    (w,) = fixed_windows(MotionCache(sample_cache, "train"), 12, seed=3, batch=12)
    masks, tp, tr = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations), protocol(name),
                                            torch.Generator().manual_seed(5))
    batched = _predictions({"m": rig.model}, {"m": rig}, rig.skeleton, w, masks, tp, tr, True)
    for key, exact in (("m", False), ("m + exact", True)):
        returned, _ = product_motion(rig, w, masks, tp, tr, exact=exact)                 # (B, T, J, 3)
        gap = (batched[key][0].double() - returned).norm(dim=-1).max()
        assert gap < 1e-3, f"{key}: {float(gap):.4f} m apart"
