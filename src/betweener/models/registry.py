"""The model registry: every architecture the project trains, and checkpoint I/O.

An architecture is a class that knows how to build its module from a
config, what its forward pass hands the losses, its own losses, and which
part of that is the motion; training, evaluation and inference ask the
registry instead of telling architectures apart by name. A checkpoint
(``betweener.checkpoint/1``, a dict of tensors and plain values, read with
``weights_only``) names its architecture in ``arch``.
"""

from __future__ import annotations

import os
from dataclasses import asdict, fields
from pathlib import Path
from typing import Protocol

import torch
from torch import nn

from betweener.core.skeleton import Skeleton
from betweener.formats.files import atomic_path
from betweener.models.skel_betweener import LEGACY, Inputs, LossWeights, ModelConfig, Outputs, SkelBetweener, losses
from betweener.models.twostage import TwoStage, TwoStageConfig, TwoStageLossWeights, twostage_losses

CHECKPOINT_FORMAT = "betweener.checkpoint/1"
# the released checkpoints ship in the repository's models/ folder; an installed package (no
# checkout around it) finds them through BETWEENER_MODELS, or is given --checkpoint PATH
MODELS = Path(os.environ.get("BETWEENER_MODELS") or Path(__file__).resolve().parents[3] / "models")
DEFAULT_CHECKPOINT = MODELS / "skel-betweener-bn2.pt"   # SKEL-Betweener, the bundled model
DEFAULT_EDITING = MODELS / "skel-betweener-star-bn2.pt"  # SKEL-Betweener*, its editing model
DEFAULT_LONG = MODELS / "skel-betweener-v2-bn2.pt"       # its long-shot model: windows beyond 30 frames


def known_options(cls: type, d: dict) -> dict:
    """``d`` when every key is a field of the dataclass ``cls``, else a one-line error naming the rest
    (a typo in a config, or a config or checkpoint written by another version of betweener)."""
    unknown = set(d) - {f.name for f in fields(cls)}
    if unknown:
        raise ValueError(f"unknown {cls.__name__} options: {', '.join(sorted(unknown))} (a typo, or written by "
                         "another version of betweener?)")
    return d


class Architecture:
    """One model family: its config and loss-weight types, its module, and its losses."""

    name: str
    config_type: type
    loss_type: type
    module_type: type
    editable = False        # has an editing variant (SKEL-Betweener*, a base motion as input)
    legacy_config: dict = {}  # what options a checkpoint's config predates mean (their old behaviour)
    legacy_loss: dict = {}

    def config(self, d: dict, checkpoint: bool = False):
        """A config from a JSON object; ``checkpoint``: stored by an older version, so missing
        options take their legacy values instead of today's defaults."""
        return self.config_type(**known_options(self.config_type, {**self.legacy_config, **d} if checkpoint else d))

    def loss_weights(self, d: dict, checkpoint: bool = False):
        return self.loss_type(**known_options(self.loss_type, {**self.legacy_loss, **d} if checkpoint else d))

    def takes_stride(self, config) -> bool:
        """Whether the model is told a window's stride (coarse windows of long shots)."""
        return False

    def build(self, config, skeleton: Skeleton) -> nn.Module:
        return self.module_type(config, skeleton.parents, skeleton.feet)

    def outputs(self, model: nn.Module, inputs: Inputs):
        """What the losses take (through forward, so that DDP sees the call)."""
        return model(inputs)

    def losses(self, outputs, w, masks, feet, weights, targets=None) -> dict[str, torch.Tensor]:
        """The loss terms and their weighted sum ``total``, on one batch, outside autocast."""
        raise NotImplementedError

    def motion(self, outputs) -> Outputs:
        """The motion in what :meth:`outputs` returned."""
        return outputs


class SkelBetweenerArchitecture(Architecture):
    name, config_type, loss_type, module_type = "skel-betweener", ModelConfig, LossWeights, SkelBetweener
    editable = True
    legacy_config = LEGACY
    legacy_loss = {"velocity": 0.0}

    def takes_stride(self, config) -> bool:
        return config.stride_input

    def losses(self, outputs, w, masks, feet, weights, targets=None):
        return losses(outputs, w, masks, feet, weights, targets)


class TwoStageArchitecture(Architecture):
    """The adapted TwoStage baseline (Qin et al. 2022): its losses need both stages' motion."""

    name, config_type, loss_type, module_type = "twostage", TwoStageConfig, TwoStageLossWeights, TwoStage

    def outputs(self, model, inputs):
        return model(inputs, with_context=True)

    def losses(self, outputs, w, masks, feet, weights, targets=None):
        return twostage_losses(outputs, w, feet, weights)

    def motion(self, outputs):
        return outputs[1]


ARCHITECTURES = {a.name: a for a in (SkelBetweenerArchitecture(), TwoStageArchitecture())}


def architecture(name: str) -> Architecture:
    if name not in ARCHITECTURES:
        raise ValueError(f"unknown arch '{name}'; choose one of {', '.join(ARCHITECTURES)}")
    return ARCHITECTURES[name]


def architecture_of(model: nn.Module) -> Architecture:
    model = getattr(model, "module", model)  # a DistributedDataParallel wrapper
    for arch in ARCHITECTURES.values():
        if isinstance(model, arch.module_type):
            return arch
    raise TypeError(f"{type(model).__name__} is no architecture of the registry")


# ---- checkpoints -------------------------------------------------------------

class RunConfig(Protocol):
    """The training run's config as a checkpoint keeps it (training.TrainConfig)."""

    def to_dict(self) -> dict: ...


def save_checkpoint(path: str | os.PathLike, model: nn.Module, skeleton: Skeleton, cfg: RunConfig,
                    optimizer=None, step: int = 0, extra: dict | None = None) -> None:
    """Write a checkpoint atomically (temp file + rename): the model, its architecture and
    config, the skeleton, the run's config (``cfg.to_dict()``), the step and the optimizer."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "format": CHECKPOINT_FORMAT,
        "model": model.state_dict(),
        "arch": architecture_of(model).name,
        "model_config": asdict(model.cfg),
        "skeleton": skeleton.to_dict(),
        "train_config": cfg.to_dict(),
        "step": step,
        **(extra or {}),
    }
    if optimizer is not None:
        state["optimizer"] = optimizer.state_dict()
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """A checkpoint's contents, read as data only (never code), with a one-line error otherwise."""
    path = Path(path)
    if not path.exists():
        hint = (" (the bundled models ship in the repository's models/ folder: set BETWEENER_MODELS to "
                "such a folder, or pass a checkpoint's path)" if path.parent == MODELS else "")
        raise FileNotFoundError(f"no checkpoint at {path}{hint}")
    try:  # weights only: a checkpoint is data; unpickling arbitrary objects would run their code
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{path}: not a betweener checkpoint (it holds more than tensors and plain values: "
                         f"{str(e).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a betweener checkpoint")
    return state


def lineage(state: dict) -> dict:
    """The training behind a checkpoint, counted from the first run of its line: its own run's
    steps, windows and seconds plus those of the runs it started from (``TrainConfig.init``),
    which a run started from another's weights counts from 0."""
    before = state.get("lineage", {})
    return {"steps": before.get("steps", 0) + state.get("step", 0),
            "windows_seen": before.get("windows_seen", 0) + state.get("windows_seen", 0),
            "train_seconds": before.get("train_seconds", 0.0) + state.get("train_seconds", 0.0)}


def load_model(path: str | os.PathLike) -> tuple[nn.Module, Skeleton, dict]:
    """A trained model in eval mode, its skeleton and the whole checkpoint."""
    state = load_checkpoint(path)
    skeleton = Skeleton.from_dict(state["skeleton"])
    arch = architecture(state.get("arch", "skel-betweener"))
    model = arch.build(arch.config(state["model_config"], checkpoint=True), skeleton)
    model.load_state_dict(state["model"])
    model.eval()
    return model, skeleton, state


def load_weights(model, weights: dict) -> list[str]:
    """Start ``model`` from the weights of another design: every tensor of the same name and shape
    is copied, an input layer that gained input columns keeps the old ones (the new start at zero),
    and modules the other design lacks keep their own start (zero where they add to a residual, so
    the function starts as it was). Returns the names that were not copied whole."""
    own = model.state_dict()
    partial = []
    for name, value in own.items():
        old = weights.get(name)
        if old is not None and old.shape == value.shape:
            value.copy_(old)
        elif old is not None and old.dim() == 2 and old.shape[0] == value.shape[0] and old.shape[1] < value.shape[1]:
            value.zero_()
            value[:, :old.shape[1]] = old
            partial.append(name)
        else:
            partial.append(name)
    unknown = set(weights) - set(own)
    if unknown:
        raise ValueError(f"these weights have no place in the model: {', '.join(sorted(unknown))}")
    model.load_state_dict(own)
    return partial
