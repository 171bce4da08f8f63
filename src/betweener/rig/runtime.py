"""Real-time inference: the model as a graph, traced to TorchScript or exported to ONNX.

Both trace the whole forward pass (initial guess, encoder, skeletal
transformer, decoder, kinematics) in float32, with dynamic batch and frame
axes, and both are called like the model, ``Inputs -> Outputs``, so that
:class:`~betweener.inference.Inbetweener` can run any of them:

- :class:`TracedBetweener`: TorchScript, the same kernels as eager torch
  without the Python between them; traced on load, in about a second.
- :func:`export_onnx` writes an ONNX graph and :class:`OnnxBetweener` runs
  it with ONNX Runtime. :func:`load_onnx` keeps one export beside its
  checkpoint, tagged with the checkpoint's SHA-256, and exports again
  whenever the tag does not match, so a stale graph is never run.

docs/model.md ("Real-time inference") has the measurements behind the
session settings and the default backend.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import fields
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from betweener.core.rotations import random_quaternion
from betweener.formats.files import atomic_path
from betweener.models.masks import Masks, sample_training_masks
from betweener.models.skel_betweener import Inputs, Outputs, SkelBetweener

# graph inputs in the order of Inputs, with the masks spelled out
INPUT_NAMES = ("positions", "rotations", "contacts", "local_rotations", "root_positions", "offsets",
               "keyframes", "position_mask", "rotation_mask", "contact_mask", "stride")
# an ONNX graph has one namespace for its values, and three outputs share a name with an input
OUTPUT_NAMES = tuple(f"out_{f.name}" for f in fields(Outputs))
GRAPH_FORMAT = "betweener.onnx/2"  # bump when the graph's inputs or outputs change
OPSET = 17
EXPORT_FRAMES = 30  # the example window traced; any length runs
CHECK_FRAMES = (2, 17, EXPORT_FRAMES, 61, 120)  # window lengths an export is checked on
TOLERANCE = 1e-4  # largest accepted difference from torch: FK positions (m), local rotation matrix entries
# PyTorch 2.16 removed TorchScript's tracer (pyproject.toml asks for less; where it is gone anyway, the
# rig runs eager torch, inference.DEFAULT_BACKEND)
TORCHSCRIPT = hasattr(torch.jit, "trace") and hasattr(torch.jit, "freeze")


def _dynamic_axes() -> dict[str, dict[int, str]]:
    axes = {name: {0: "batch", 1: "frames"} for name in INPUT_NAMES + OUTPUT_NAMES}
    axes["offsets"] = axes["stride"] = {0: "batch"}
    return axes


def flatten_inputs(inputs: Inputs) -> tuple[torch.Tensor, ...]:
    """Inputs as the graph takes them, in INPUT_NAMES order."""
    m = inputs.masks
    return (inputs.positions, inputs.rotations, inputs.contacts, inputs.local_rotations, inputs.root_positions,
            inputs.offsets, m.keyframes, m.position, m.rotation, m.contact, inputs.strides())


class TensorForward(nn.Module):
    """The model's forward on plain tensors (what tracing needs): INPUT_NAMES in, OUTPUT_NAMES out."""

    def __init__(self, model: SkelBetweener):
        super().__init__()
        self.model = model

    def forward(self, positions, rotations, contacts, local_rotations, root_positions, offsets,
                keyframes, position_mask, rotation_mask, contact_mask, stride) -> tuple[torch.Tensor, ...]:
        masks = Masks(keyframes, position_mask, rotation_mask, contact_mask)
        out = self.model(Inputs(positions, rotations, contacts, local_rotations, root_positions, offsets, masks,
                                stride=stride))
        return tuple(getattr(out, f.name) for f in fields(Outputs))


def example_inputs(model: SkelBetweener, frames: int, batch: int = 1, offsets: torch.Tensor | None = None,
                   generator: torch.Generator | None = None) -> Inputs:
    """Random valid inputs for ``model``: keyframes at both ends and up to 10% sparse constraints.

    ``offsets`` (J, 3), the skeleton's bone offsets, default to random ones.
    Unit quaternions, contacts 0 or 1; the values are not a motion, which is
    all an export, a comparison of backends or a latency measurement needs.
    """
    j = len(model.parents)
    masks = sample_training_masks(batch, frames, j, model.feet, generator=generator)
    if offsets is None:
        offsets = 0.1 * torch.randn(j, 3, generator=generator)
    return Inputs(positions=torch.randn(batch, frames, j, 3, generator=generator),
                  rotations=random_quaternion((batch, frames, j), generator=generator),
                  contacts=(torch.rand(batch, frames, j, generator=generator) < 0.5).float(),
                  local_rotations=random_quaternion((batch, frames, j), generator=generator),
                  root_positions=torch.randn(batch, frames, 3, generator=generator),
                  offsets=offsets.float().expand(batch, j, 3).contiguous(), masks=masks)


@contextmanager
def intra_op_threads(threads: int):
    """Run torch on ``threads`` intra-op threads inside the block, and restore its setting after."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextmanager
def _tracing():
    """The context both tracers run in: no autograd or autocast, and none of their warnings.

    The tracer warns about shape checks (``rotations._check_shape``) and
    constant tables (the skeleton's parents), which hold for every input;
    nothing in the forward pass branches on data. Both tracers are
    deprecated in favour of torch.export (docs/model.md says why they are
    used all the same).
    """
    with torch.no_grad(), torch.autocast("cpu", enabled=False), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", FutureWarning)       # torch.jit.trace
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.onnx.export(dynamo=False)
        yield


def _example(model: SkelBetweener) -> tuple[torch.Tensor, ...]:
    # batch 2, so that no size-1 axis gets traced as a broadcast
    return flatten_inputs(example_inputs(model, EXPORT_FRAMES, batch=2, generator=torch.Generator().manual_seed(0)))


class TracedBetweener:
    """The model traced to TorchScript; called like the model: Inputs -> Outputs.

    TorchScript optimises a graph over its first two runs (10x slower ones),
    so those are made here, on the example window, rather than on a request.
    """

    def __init__(self, model: SkelBetweener):
        if not TORCHSCRIPT:
            raise RuntimeError(f"the torchscript backend: PyTorch {torch.__version__} has no TorchScript tracer "
                               "(removed in 2.16); use the 'torch' or 'onnx' backend")
        example = _example(model)
        with _tracing():
            # frozen: weights become constants the optimiser folds in (about 15% faster, same bits)
            self.graph = torch.jit.freeze(torch.jit.trace(TensorForward(model).eval(), example, check_trace=False))
            for _ in range(2):
                self.graph(*example)

    def __call__(self, inputs: Inputs) -> Outputs:
        with torch.no_grad():
            return Outputs(*self.graph(*flatten_inputs(inputs)))


def export_onnx(model: SkelBetweener, path: str | os.PathLike, metadata: dict[str, str] | None = None) -> Path:
    """Write ``model``'s forward pass as an ONNX graph at ``path`` (atomically); returns the path.

    Float32 throughout (no autocast), batch and frame axes dynamic. The graph
    takes INPUT_NAMES (the masks as bool tensors) and returns OUTPUT_NAMES,
    the fields of Outputs. ``metadata`` is stored in the model's properties,
    along with ``format`` = GRAPH_FORMAT.
    """
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, _tracing():
        # the TorchScript-based exporter, several times faster than the torch.export one
        # (docs/model.md); tracing records the shape arithmetic, so the frame axis
        # stays dynamic (checked by tests and by `betweener export-onnx`)
        torch.onnx.export(TensorForward(model).eval(), _example(model), tmp, dynamo=False, opset_version=OPSET,
                          input_names=list(INPUT_NAMES), output_names=list(OUTPUT_NAMES),
                          dynamic_axes=_dynamic_axes())
        graph = onnx.load(tmp)
        onnx.helper.set_model_props(graph, {"format": GRAPH_FORMAT, **(metadata or {})})
        onnx.save(graph, tmp)
    return path


def session_options(threads: int = 1):
    """ONNX Runtime options for one small graph on a few CPU cores (measured in docs/model.md).

    Denormals are flushed to zero: the attention's masked scores make
    softmax's exp underflow, and on denormals ONNX Runtime's softmax was
    6x slower.
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.set_denormal_as_zero", "1")
    return opts


class OnnxBetweener:
    """An exported SkelBetweener run by ONNX Runtime on the CPU; called like the model: Inputs -> Outputs.

    The session is built and run on a thread of its own: building it sets
    flush-to-zero on the building thread for good, which must not change the
    caller's own arithmetic.
    """

    def __init__(self, path: str | os.PathLike, options=None):
        """``options``: an onnxruntime.SessionOptions, by default session_options()."""
        import onnxruntime as ort

        self.path = Path(path)
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="onnxruntime")
        self.session = self._thread.submit(ort.InferenceSession, str(self.path), options or session_options(),
                                           providers=["CPUExecutionProvider"]).result()
        names = tuple(i.name for i in self.session.get_inputs())
        if names != INPUT_NAMES:
            raise ValueError(f"{self.path}: not a betweener graph (inputs {', '.join(names)})")
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)

    def __call__(self, inputs: Inputs) -> Outputs:
        feed = {name: _numpy(x) for name, x in zip(INPUT_NAMES, flatten_inputs(inputs))}
        out = self._thread.submit(self.session.run, list(OUTPUT_NAMES), feed).result()
        return Outputs(*(torch.from_numpy(y) for y in out))


def _numpy(x: torch.Tensor) -> np.ndarray:
    x = x.detach().cpu()
    return x.numpy() if x.dtype == torch.bool else x.float().numpy()


def file_digest(path: str | os.PathLike) -> str:
    """SHA-256 of a file, hex."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def export_metadata(checkpoint: str | os.PathLike) -> dict[str, str]:
    """The tag of a graph exported from ``checkpoint``: its SHA-256, which load_onnx checks."""
    return {"checkpoint_sha256": file_digest(checkpoint)}


def onnx_path(checkpoint: str | os.PathLike) -> Path:
    """Where the export of a checkpoint is kept: beside it, ``models/<name>.onnx``."""
    return Path(checkpoint).with_suffix(".onnx")


def load_onnx(checkpoint: str | os.PathLike, model: SkelBetweener, options=None) -> OnnxBetweener:
    """The ONNX graph of ``checkpoint`` (whose weights ``model`` holds), exported again unless cached.

    The cached graph beside the checkpoint (:func:`onnx_path`) is used only
    when it was exported from a checkpoint with the same SHA-256 in the
    current GRAPH_FORMAT; a missing, unreadable or stale one is replaced. A
    read-only folder gets an export for this process alone.
    """
    from onnxruntime.capi.onnxruntime_pybind11_state import Fail, InvalidGraph, InvalidProtobuf

    path, tag = onnx_path(checkpoint), export_metadata(checkpoint)
    wanted = {"format": GRAPH_FORMAT, **tag}
    if path.exists():
        try:
            cached = OnnxBetweener(path, options)
            if all(cached.metadata.get(k) == v for k, v in wanted.items()):
                return cached
        except (ValueError, Fail, InvalidGraph, InvalidProtobuf):
            pass  # not a graph we can run: exported again below
    try:
        return OnnxBetweener(export_onnx(model, path, tag), options)
    except OSError:
        with tempfile.TemporaryDirectory() as tmp:  # the session holds the graph in memory once built
            return OnnxBetweener(export_onnx(model, Path(tmp) / path.name, tag), options)


def max_differences(model: SkelBetweener, runner: Callable[[Inputs], Outputs], frames=CHECK_FRAMES,
                    batch: int = 1, offsets: torch.Tensor | None = None, seed: int = 0) -> dict[str, float]:
    """Largest absolute difference between a backend ``runner`` and ``model`` on random windows of each
    length, per output (FK positions in meters, local rotations as matrix entries)."""
    g = torch.Generator().manual_seed(seed)
    worst = {f.name: 0.0 for f in fields(Outputs)}
    for t in frames:
        inputs = example_inputs(model, t, batch, offsets, generator=g)
        with torch.no_grad():
            want = model(inputs)
        got = runner(inputs)
        for name in worst:
            worst[name] = max(worst[name], (getattr(got, name) - getattr(want, name)).abs().max().item())
    return worst
