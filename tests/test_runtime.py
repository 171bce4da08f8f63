import shutil

import numpy as np
import pytest
import torch

from betweener.cli import main
from betweener.core.skeleton import Skeleton
from betweener.formats.motion import load_motion
from betweener.models.registry import save_checkpoint
from betweener.models.skel_betweener import ModelConfig, SkelBetweener
from betweener.rig import runtime
from betweener.rig.inference import Inbetweener, request_from_motion
from betweener.training.train import TrainConfig

TINY = ModelConfig(width=32, layers=1, heads=2, time_encoding=8)  # exports in about 2 s
# for the tests of caching, where the skeleton does not matter: fewer joints export faster
FOUR_JOINTS = Skeleton.from_hierarchy(["Hips", "Foot_L", "Foot_R", "Head"], [-1, 0, 0, 0],
                                      [[0, 0, 0], [0.1, -0.9, 0], [-0.1, -0.9, 0], [0, 0.6, 0]])


def _save_tiny(path, skeleton, seed: int):
    """A small model with a non-zero decoder (so its output differs from the interpolated guess)."""
    torch.manual_seed(seed)
    model = SkelBetweener(TINY, skeleton.parents, skeleton.feet)
    torch.nn.init.normal_(model.decoder.net[-1].weight, std=0.05)
    save_checkpoint(path, model, skeleton, TrainConfig())
    return path


@pytest.fixture(scope="module")
def motion(walk):
    return load_motion(walk).with_contacts()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, motion):
    return _save_tiny(tmp_path_factory.mktemp("ckpt") / "tiny.pt", motion.skeleton, seed=0)


@pytest.fixture(scope="module")
def rigs(checkpoint):
    """The same checkpoint on both backends; the onnx one exports it beside the checkpoint."""
    return Inbetweener.load(checkpoint, backend="torch"), Inbetweener.load(checkpoint, backend="onnx")


def _refuse_export(*args, **kwargs):
    raise AssertionError("exported again")


def test_export_agrees_with_torch_at_any_length_and_batch(rigs):
    torch_rig, onnx_rig = rigs
    assert isinstance(onnx_rig.forward, runtime.OnnxBetweener)
    # the graph was traced on 30 frames and batch 2; 2 frames is shorter than the temporal radius
    for batch, frames in ((1, (2, 5, 17, 30, 61, 120)), (3, (5, 61))):
        diff = runtime.max_differences(torch_rig.model, onnx_rig.forward, frames, batch)
        assert max(diff.values()) <= runtime.TOLERANCE, diff


@pytest.mark.skipif(not runtime.TORCHSCRIPT, reason="this torch has no TorchScript tracer")
def test_torchscript_agrees_with_torch_at_any_length(rigs):
    model = rigs[0].model
    diff = runtime.max_differences(model, runtime.TracedBetweener(model), frames=(2, 5, 61))
    assert max(diff.values()) <= runtime.TOLERANCE, diff


def test_onnx_backend_keeps_keyframes_exactly_and_agrees_with_torch(rigs, motion):
    req = request_from_motion(motion, 40, 30, positions=[(12, "Hand_L")], rotations=[(15, "Head")],
                              contacts=[(9, "Foot_L")])
    a, b = (rig(req) for rig in rigs)
    rot, root = np.asarray(b["rotations"]), np.asarray(b["root_positions"])
    for f in (0, 29):
        assert np.array_equal(rot[f], motion.local_rotations[40 + f])
        assert np.array_equal(root[f], motion.root_positions[40 + f])
    np.testing.assert_allclose(np.asarray(b["positions"]), np.asarray(a["positions"]), atol=1e-4, rtol=0)
    np.testing.assert_allclose(np.asarray(b["contacts"]), np.asarray(a["contacts"]), atol=1e-4, rtol=0)


def test_stale_or_broken_cached_graph_is_exported_again(tmp_path, checkpoint, rigs):
    ckpt = _save_tiny(tmp_path / "tiny.pt", FOUR_JOINTS, seed=1)  # another model ...
    cached = runtime.onnx_path(ckpt)
    shutil.copy(runtime.onnx_path(checkpoint), cached)           # ... beside the first one's graph
    rig = Inbetweener.load(ckpt, backend="onnx")
    assert rig.forward.metadata["checkpoint_sha256"] == runtime.file_digest(ckpt)
    assert max(runtime.max_differences(rig.model, rig.forward, frames=(9,)).values()) <= runtime.TOLERANCE
    cached.write_bytes(b"not a graph")
    rig = Inbetweener.load(ckpt, backend="onnx")
    assert rig.forward.metadata["checkpoint_sha256"] == runtime.file_digest(ckpt)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.onnx", "tiny.pt"]  # no temporary files left


def test_unwritable_cache_folder_still_gives_a_graph(tmp_path, monkeypatch):
    ckpt = _save_tiny(tmp_path / "tiny.pt", FOUR_JOINTS, seed=0)
    (tmp_path / "file").write_text("")
    monkeypatch.setattr(runtime, "onnx_path", lambda ckpt: tmp_path / "file" / "tiny.onnx")
    rig = Inbetweener.load(ckpt, backend="onnx")
    assert max(runtime.max_differences(rig.model, rig.forward, frames=(9,)).values()) <= runtime.TOLERANCE


def test_requests_run_on_the_rigs_threads_and_leave_torchs_setting(rigs, motion):
    rig = rigs[0]
    seen = []
    model = rig.forward
    rig.forward = lambda inputs: seen.append(torch.get_num_threads()) or model(inputs)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        rig(request_from_motion(motion, 0, 12))
        assert seen == [rig.threads] == [1] and torch.get_num_threads() == 2
    finally:
        rig.forward = model
        torch.set_num_threads(before)


def test_unknown_backend_is_refused(checkpoint):
    with pytest.raises(ValueError, match="unknown backend 'tensorrt'; choose one of torchscript, onnx, torch"):
        Inbetweener.load(checkpoint, backend="tensorrt")


def test_export_onnx_command_checks_the_graph(tmp_path, capsys, monkeypatch):
    ckpt = _save_tiny(tmp_path / "tiny.pt", FOUR_JOINTS, seed=0)
    assert main(["export-onnx", "--checkpoint", str(ckpt)]) == 0
    out = capsys.readouterr().out
    assert "tiny.onnx" in out and "FK positions" in out and "local rotations" in out
    # written where the onnx backend looks for it, and used from there
    monkeypatch.setattr(runtime, "export_onnx", _refuse_export)
    assert Inbetweener.load(ckpt, backend="onnx").forward.path == tmp_path / "tiny.onnx"


def test_without_torchscript_the_torchscript_backend_says_so(rigs, monkeypatch):
    """PyTorch 2.16 has no TorchScript tracer: asking for that backend there is a clear error (the
    default backend is then eager torch, inference.DEFAULT_BACKEND)."""
    monkeypatch.setattr(runtime, "TORCHSCRIPT", False)
    with pytest.raises(RuntimeError, match="no TorchScript tracer"):
        runtime.TracedBetweener(rigs[0].model)
