"""Training SKEL-Betweener: ``betweener train``.

One process or many (``torchrun --nproc_per_node=N``, PyTorch DDP on gloo for
CPU or nccl for CUDA). Each step draws a batch of canonical windows (10-30
frames) with random constraints (models/masks.py), runs the model under
bfloat16 autocast where the hardware has it, and takes an AdamW step with
gradient clipping on a warm-up + cosine schedule. Every ``eval_every`` steps
rank 0 measures the fixed validation windows (in-distribution protocol,
5% constraints), writes the CSV log and the training-curve PNG, and saves
``last.pt``; ``best.pt`` (and the ``--release`` file) when validation
improved (motion L2P, plus ``select_ood_weight`` x the OOD constraint
L2P). A checkpoint holds the model, optimizer, schedule position, RNG
states and config, so ``--resume`` continues exactly where it stopped, and
the training data's neutral pose (data.neutral_pose), where new shots start.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch
import torch.distributed as dist
from tqdm import tqdm

from betweener.core.rotations import quaternion_to_matrix
from betweener.data.cache import MotionCache, WindowSampler, neutral_pose
from betweener.evaluation.metrics import MetricTotals
from betweener.evaluation.protocols import PROTOCOLS, sample_eval_constraints
from betweener.formats.files import atomic_write
from betweener.models.base_motion import base_from_model, random_bases, with_base
from betweener.models.masks import Masks, keyframe_masks, move_constraints, position_set, sample_training_masks
from betweener.models.registry import (
    architecture,
    architecture_of,
    known_options,
    lineage,
    load_checkpoint,
    load_model,
    load_weights,
    save_checkpoint,
)
from betweener.models.skel_betweener import (
    PRESETS,
    LossWeights,
    ModelConfig,
    SkelBetweener,
    constrained_inputs,
    inputs_from_windows,
)
from betweener.models.twostage import TwoStageConfig, TwoStageLossWeights
from betweener.training.editing import base_motion_loss, preservation_weights, sample_edit_masks


@dataclass
class TrainConfig:
    """Everything a run needs; the defaults train the CPU preset on Bandai-Namco-2."""

    data: str = "data/bn2"
    out: str = "runs/cpu"
    arch: str = "skel-betweener"   # or "twostage", the adapted baseline (twostage.py)
    model: ModelConfig | TwoStageConfig = field(default_factory=ModelConfig)
    loss: LossWeights | TwoStageLossWeights = field(default_factory=LossWeights)
    batch_size: int = 64
    min_frames: int = 10
    max_frames: int = 30
    mirror: bool = True
    # share of batches of coarse windows (samples 1.5-max_stride frames apart), which the
    # coarse pass of a long shot runs on (inference.py); 0 in checkpoints that predate it
    strided: float = 0.3
    max_stride: float = 9.0
    max_constraint_ratio: float = 0.1
    # share of windows with no interior constraint (models/masks.py; 0 in checkpoints that predate it)
    keyframes_only: float = 0.25
    # share of windows whose sparse constraints are moved off the motion as in
    # the OOD protocol, the handle losses aimed at the moved values: windows
    # cut from real motion never ask for a reach the motion does not make
    ood_fraction: float = 0.25
    lr: float = 1e-3
    min_lr_ratio: float = 0.1
    weight_decay: float = 0.01
    warmup_steps: int = 500
    steps: int = 40_000
    grad_clip: float = 1.0
    eval_every: int = 250
    eval_windows: int = 512
    bf16: bool = True
    seed: int = 0
    threads: int = 0  # 0: all cores (divided among local processes)
    # SKEL-Betweener* (training/editing.py): "" trains inbetweening; "model" gives each window the base
    # motion that ``base_model`` makes from a disjoint constraint set (section 4.1); "random" gives
    # it another clip, the paper's ablation
    base: str = ""
    base_model: str = "models/skel-betweener-bn2.pt"
    base_motion_weight: float = 1.0   # w_BM, eq. 14
    preservation_ramp: float = 5.0    # frames over which w_ME rises from 0 (a constrained frame) to 1
    init: str = ""                    # start from this checkpoint's weights (fresh optimizer and schedule)
    # what "improved" means: validation motion L2P + this x the OOD constraint L2P (both m); 0 is
    # motion L2P alone, 0.1 trades 1 mm of motion error for 1 cm of constraint reach
    select_ood_weight: float = 0.0
    # decay of an exponential moving average of the weights (0: none). Validation measures the
    # average, and checkpoints ship it as "model" (what every reader runs) beside the raw weights
    # ("raw_model"), which training resumes from. Averaging steps 39,000-40,000 of the released
    # run's five kept checkpoints lowered its criterion 0.01586 -> 0.01566 (docs/model.md).
    ema: float = 0.999

    def __post_init__(self):
        if self.base not in ("", "model", "random"):
            raise ValueError(f"base: expected '', 'model' or 'random', got '{self.base}'")
        arch = architecture(self.arch)
        if self.base and not arch.editable:
            raise ValueError(f"base: {arch.name} has no editing variant")
        if arch.editable and self.model.editing != bool(self.base):
            self.model = replace(self.model, editing=bool(self.base))
        if not arch.takes_stride(self.model):
            self.strided = 0.0  # coarse windows only for a model that is told their stride

    @classmethod
    def from_dict(cls, d: dict, checkpoint: bool = False) -> "TrainConfig":
        """A config from a JSON object; ``checkpoint``: one stored in a checkpoint, whose missing
        fields predate them (the model's options then take model.LEGACY, the velocity loss 0)."""
        d = dict(known_options(cls, d))
        arch = architecture(d.setdefault("arch", "skel-betweener"))
        if isinstance(d.get("model"), str):
            d["model"] = PRESETS[d["model"]]
        elif isinstance(d.get("model"), dict):
            d["model"] = arch.config(d["model"], checkpoint)
        d.setdefault("model", arch.config_type())
        if isinstance(d.get("loss"), dict):
            d["loss"] = arch.loss_weights(d["loss"], checkpoint)
        d.setdefault("loss", arch.loss_type())
        if checkpoint:
            d.setdefault("ema", 0.0)
            d.setdefault("keyframes_only", 0.0)
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Linear warm-up, then cosine decay to min_lr_ratio * lr at ``cfg.steps`` (and flat after)."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    return cfg.lr * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


# ---- validation --------------------------------------------------------------

@dataclass
class ValidationSet:
    """Fixed validation batches: windows with in-distribution and OOD constraint sets, and for
    an editing model a base motion each, made from a disjoint set of positions (5%). The
    in-distribution windows are also measured with their keyframes alone (val_keyframes_l2p)."""

    batches: list

    @classmethod
    def build(cls, cache: MotionCache, windows: int, min_frames: int, max_frames: int, seed: int = 1234,
              batch: int = 64, base_model=None) -> "ValidationSet":
        g = torch.Generator().manual_seed(seed)
        g_ood = torch.Generator().manual_seed(seed + 1)
        g_base = torch.Generator().manual_seed(seed + 2)
        sampler = WindowSampler(cache, batch_size=batch, min_frames=min_frames, max_frames=max_frames, seed=seed)
        batches = []
        for _ in range(max(1, windows // batch)):
            w = sampler.sample()
            true_rot = quaternion_to_matrix(w.rotations)
            masks, _, _ = sample_eval_constraints(w.positions, true_rot, PROTOCOLS["in-distribution"], g)
            ood = sample_eval_constraints(w.positions, true_rot, PROTOCOLS["ood"], g_ood)
            base = None
            if base_model is not None:
                masks_a = position_set(masks.keyframes, w.shape[2], PROTOCOLS["in-distribution"].probability, g_base,
                                       masks.position | masks.rotation)
                base = base_from_model(base_model, inputs_from_windows(w, masks_a))
            batches.append((w, masks, ood, base))
        return cls(batches)

    @torch.no_grad()
    def evaluate(self, model: SkelBetweener, bf16: bool) -> dict[str, float]:
        model.eval()
        ours, interp, ours_ood, bases, keys = (MetricTotals() for _ in range(5))
        loss_sum = 0.0
        device = next(model.parameters()).device
        for w, masks, (ood_masks, ood_pos, ood_rot), base in self.batches:
            w, masks, ood_masks, ood_pos, ood_rot = w.to(device), masks.to(device), ood_masks.to(device), \
                ood_pos.to(device), ood_rot.to(device)
            if base is not None:
                base = tuple(x.to(device) for x in base)
            arch = architecture_of(model)
            inputs, inputs_ood = inputs_from_windows(w, masks), constrained_inputs(w, ood_masks, ood_pos, ood_rot)
            if base is not None:
                inputs, inputs_ood = with_base(inputs, base), with_base(inputs_ood, base)
            key_masks = keyframe_masks(*w.shape, device=device)
            inputs_keys = inputs_from_windows(w, key_masks)
            if base is not None:
                inputs_keys = with_base(inputs_keys, base)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                outputs = arch.outputs(model, inputs)
                out_ood = model(inputs_ood)
                out_keys = model(inputs_keys)
            loss_sum += float(arch.losses(outputs, w, masks, model.feet, arch.loss_type())["total"])
            out = arch.motion(outputs)
            true_rot = quaternion_to_matrix(w.rotations)
            ours.add(out.fk_positions, out.fk_rotations, w.positions, true_rot, masks,
                     true_contacts=w.contacts, feet=model.feet)
            ours_ood.add(out_ood.fk_positions, out_ood.fk_rotations, w.positions, true_rot, ood_masks,
                         ood_pos, ood_rot)
            keys.add(out_keys.fk_positions, out_keys.fk_rotations, w.positions, true_rot, key_masks)
            guess = _interpolation(model, w, masks)
            interp.add(guess[0], guess[1], w.positions, true_rot, masks, true_contacts=w.contacts, feet=model.feet)
            if base is not None:
                bases.add(base[0], quaternion_to_matrix(base[1]), w.positions, true_rot, masks)
        model.train()
        res = {f"val_{k}": v for k, v in ours.result().items()}
        res.update({f"interp_{k}": v for k, v in interp.result().items()})
        res["val_ood_constraint_l2p"] = ours_ood.result()["constraint_l2p"]
        res["val_keyframes_l2p"] = keys.result()["l2p"]
        res["val_loss"] = loss_sum / len(self.batches)
        res["val_l2p_ratio"] = res["val_l2p"] / res["interp_l2p"]
        if bases.counts["l2p"]:
            res["base_l2p"] = bases.result()["l2p"]
        return res


def off_motion_constraints(w, masks: Masks, fraction: float,
                           generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Constraint values for training: in a random ``fraction`` of the windows the sparse
    constraints are moved as the OOD protocol moves them, elsewhere they are the truth.

    Returns: positions (B, T, J, 3) and global rotations (B, T, J, 3, 3).
    """
    moved = (torch.rand(w.shape[0], generator=generator) < fraction).to(w.positions.device)[:, None, None]  # (B, 1, 1)
    sparse = masks.constrained()
    proto = PROTOCOLS["ood"]
    return move_constraints(w.positions, quaternion_to_matrix(w.rotations), sparse.position & moved,
                            sparse.rotation & moved, proto.position_offset, proto.rotation_angle, generator)


def _interpolation(model: SkelBetweener, w, masks):
    """The per-joint interpolation baseline: lerp positions, slerp orientations."""
    from betweener.models.features import initial_guess

    pos, rot, _ = initial_guess(w.positions, w.rotations, w.contacts, masks, model.feet)
    return pos, quaternion_to_matrix(rot)


# ---- the loop ----------------------------------------------------------------

def _distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank), initialising the process group under torchrun."""
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) == 1:
        return 0, 1, 0
    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", 0))


def train(cfg: TrainConfig, resume: str | None = None, release: str | None = None,
          max_steps: int | None = None, max_minutes: float | None = None, progress: bool = True,
          keep_steps: bool = False) -> dict:
    """Train (or continue) a model; returns the last validation figures.

    ``max_steps`` / ``max_minutes`` stop this invocation early (the schedule
    still runs to ``cfg.steps``), so long training happens in resumable pieces.
    ``keep_steps`` also keeps each validated step's checkpoint as
    ``OUT/steps/step_N.pt``: release candidates, which the criterion alone does
    not rank (benchmarks/release_candidates.py measures what the rig makes of them).
    """
    rank, world, local_rank = _distributed()
    device = torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", world))
    torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // local_world))
    torch.manual_seed(cfg.seed + rank)
    out = Path(cfg.out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))

    cache = MotionCache(cfg.data, "train")
    run = _Run(cfg, rank, world, device, cache, start_from_init=not resume)
    if resume:
        run.resume(load_checkpoint(resume))
    net = torch.nn.parallel.DistributedDataParallel(run.model) if world > 1 else run.model
    val = ValidationSet.build(MotionCache(cfg.data, "validation"), cfg.eval_windows, cfg.min_frames,
                              cfg.max_frames, base_model=run.base_model) if rank == 0 else None
    pose = None
    if rank == 0:  # shipped in every checkpoint: the rig starts a new shot from it
        rotations, root = neutral_pose(cache)
        pose = {"rotations": rotations.tolist(), "root_position": root.tolist()}
    end = cfg.steps if max_steps is None else min(cfg.steps, run.step + max_steps)
    started = time.perf_counter()
    bar = tqdm(total=end, initial=run.step, desc="train", unit="step", disable=not progress or rank != 0)
    if resume and rank == 0:
        _warn_of_a_replay(out / "last.pt", Path(resume), run.step)
        _continue_log(out / "log.csv", Path(resume), run.step)
    last = {}
    loss_sum, loss_steps = 0.0, 0  # the mean training loss since the last validation
    while run.step < end:
        terms, grad_norm = run.train_step(net)
        loss = float(terms["total"].detach())
        loss_sum, loss_steps = loss_sum + loss, loss_steps + 1
        bar.update()
        bar.set_postfix(loss=f"{loss:.4f}")
        timed_out = max_minutes is not None and time.perf_counter() - started > 60 * max_minutes
        if rank == 0 and (run.step % cfg.eval_every == 0 or run.step == end or timed_out):
            elapsed = run.wall + time.perf_counter() - started
            last = {"step": run.step, "windows_seen": run.seen, "train_seconds": round(elapsed, 1),
                    "lr": learning_rate(cfg, run.step), "loss": loss_sum / loss_steps, "grad_norm": float(grad_norm),
                    **{f"loss_{k}": float(v.detach()) for k, v in terms.items() if k != "total"}}
            last.update(val.evaluate(run.released, run.bf16))
            loss_sum, loss_steps = 0.0, 0
            improved = run.record(last, elapsed, pose, release, keep_steps)
            bar.write(f"step {run.step}: val L2P {last['val_l2p']:.4f} m ({last['val_l2p_ratio']:.3f} x "
                      f"interpolation), GeoR {last['val_geor']:.4f}, constraint L2P "
                      f"{last['val_constraint_l2p']:.4f}, OOD {last['val_ood_constraint_l2p']:.4f}"
                      + (" *" if improved else ""))
        if timed_out:
            break
    bar.close()
    if world > 1:
        dist.barrier()
    return last


class _Run:
    """One process's training state: model, optimizer, data and mask streams, and progress."""

    def __init__(self, cfg: TrainConfig, rank: int, world: int, device: torch.device, cache: MotionCache,
                 start_from_init: bool = True):
        self.cfg, self.rank, self.world, self.device = cfg, rank, world, device
        self.skeleton = cache.skeleton
        self.sampler = WindowSampler(cache, cfg.batch_size, cfg.min_frames, cfg.max_frames, mirror=cfg.mirror,
                                     seed=cfg.seed + 1000 * rank, strided=cfg.strided, max_stride=cfg.max_stride)
        self.mask_rng = torch.Generator().manual_seed(cfg.seed + 7 + 1000 * rank)
        self.arch = architecture(cfg.arch)
        self.model = self.arch.build(cfg.model, self.skeleton).to(device)
        self.before = lineage({})  # the training of the runs this one started from
        if cfg.init and start_from_init:  # a fresh run from another run's weights
            init = load_checkpoint(cfg.init)
            fresh = load_weights(self.model, init["model"])
            self.before = lineage(init)
            if fresh and rank == 0:
                print(f"from {cfg.init}; new or widened: {', '.join(fresh)}")
        self.base_model = load_model(cfg.base_model)[0].to(device) if cfg.base else None
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.average = copy.deepcopy(self.model).requires_grad_(False) if cfg.ema else None
        self.bf16 = cfg.bf16 and device.type == "cpu" and native_bf16()
        self.step, self.best, self.seen, self.wall = 0, math.inf, 0, 0.0

    def resume(self, state: dict) -> None:
        """Continue exactly where a checkpoint stopped: weights, optimizer, progress and RNG streams."""
        self.model.load_state_dict(state.get("raw_model", state["model"]))
        if self.average is not None:  # a checkpoint written without an average starts one from its weights
            self.average.load_state_dict(state["model"])
        if "optimizer" in state:
            self.opt.load_state_dict(state["optimizer"])
        self.step = state["step"]
        metrics = state.get("metrics") or {}
        self.best = state.get("best_val_l2p", math.inf)  # the best selection score so far
        if state["train_config"].get("select_ood_weight", 0.0) != self.cfg.select_ood_weight and metrics:
            self.best = selection_score(self.cfg, metrics)  # a new criterion: the resumed checkpoint sets the bar
        self.seen, self.wall = state.get("windows_seen", 0), state.get("train_seconds", 0.0)
        self.before = state.get("lineage", self.before)
        streams = state.get("rng", {}).get(str(self.rank))
        if streams:
            self.sampler.load_state_dict(streams["sampler"])
            self.mask_rng.set_state(streams["masks"])
            torch.set_rng_state(streams["torch"])

    def train_step(self, net: torch.nn.Module) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """One optimizer step on a fresh batch; returns the loss terms and the gradient norm."""
        cfg, feet = self.cfg, self.skeleton.feet
        for group in self.opt.param_groups:
            group["lr"] = learning_rate(cfg, self.step)
        w = self.sampler.sample().to(self.device)
        b, t, j = w.shape
        if cfg.base:  # a training pair (training/editing.py): set A makes the base motion, set B edits it
            masks_a, masks = sample_edit_masks(b, t, j, feet, cfg.max_constraint_ratio, self.mask_rng)
            masks_a, masks = masks_a.to(self.device), masks.to(self.device)
        else:
            masks = sample_training_masks(b, t, j, feet, cfg.max_constraint_ratio, self.mask_rng,
                                          keyframes_only=cfg.keyframes_only).to(self.device)
        targets = off_motion_constraints(w, masks, cfg.ood_fraction, self.mask_rng)
        inputs = constrained_inputs(w, masks, *targets)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            if cfg.base:
                base = (base_from_model(self.base_model, inputs_from_windows(w, masks_a)) if cfg.base == "model"
                        else random_bases(w))
                inputs = with_base(inputs, base)
            outputs = self.arch.outputs(net, inputs)
        terms = self.arch.losses(outputs, w, masks, feet, cfg.loss, targets)
        if cfg.base:
            weights = preservation_weights(masks, cfg.preservation_ramp)
            terms["bm"] = base_motion_loss(outputs, base, weights, cfg.loss)
            terms["total"] = terms["total"] + cfg.base_motion_weight * terms["bm"]
        self.opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
        self.opt.step()
        self._update_average()
        self.step += 1
        self.seen += b * self.world
        return terms, grad_norm

    @torch.no_grad()
    def _update_average(self) -> None:
        if self.average is None:
            return
        decay = min(self.cfg.ema, (1 + self.step) / (10 + self.step))  # a fresh run's first steps weigh less
        for a, w in zip(self.average.state_dict().values(), self.model.state_dict().values()):
            if a.is_floating_point():
                a.lerp_(w, 1 - decay)
            else:
                a.copy_(w)

    @property
    def released(self) -> torch.nn.Module:
        """The weights validation measures and checkpoints ship: the average where there is one."""
        return self.model if self.average is None else self.average

    def record(self, metrics: dict, elapsed: float, pose: dict | None, release: str | None,
               keep_steps: bool = False) -> bool:
        """Log a validation, write last.pt (kept as steps/step_N.pt too with ``keep_steps``), and
        best.pt (and the release) when it improved."""
        out = Path(self.cfg.out)
        score = selection_score(self.cfg, metrics)
        improved = score < self.best
        self.best = min(self.best, score)
        _append_csv(out / "log.csv", metrics)
        plot_training_curve(out / "log.csv", out / "training_curve.png")
        rng = {str(self.rank): {"sampler": self.sampler.state_dict(), "masks": self.mask_rng.get_state(),
                                "torch": torch.get_rng_state()}}
        extra = {"best_val_l2p": self.best, "windows_seen": self.seen, "train_seconds": elapsed, "rng": rng,
                 "metrics": metrics, "neutral_pose": pose, "lineage": self.before}
        if self.average is not None:
            extra["raw_model"] = self.model.state_dict()
        save_checkpoint(out / "last.pt", self.released, self.skeleton, self.cfg, self.opt, self.step, extra)
        if keep_steps:
            (out / "steps").mkdir(exist_ok=True)
            atomic_write(out / "steps" / f"step_{self.step}.pt", (out / "last.pt").read_bytes())
        if improved:
            atomic_write(out / "best.pt", (out / "last.pt").read_bytes())
            if release:
                save_checkpoint(release, self.released, self.skeleton, self.cfg, self.opt, self.step, extra)
                stem = Path(release).with_suffix("")
                shutil.copyfile(out / "log.csv", f"{stem}.log.csv")
                shutil.copyfile(out / "training_curve.png", f"{stem}.curve.png")
        return improved


def selection_score(cfg: TrainConfig, metrics: dict) -> float:
    """The validation figure whose improvement releases a checkpoint (lower is better)."""
    return metrics["val_l2p"] + cfg.select_ood_weight * metrics["val_ood_constraint_l2p"]


def _warn_of_a_replay(last: Path, resume: Path, step: int) -> None:
    """Say so when the run folder's own last checkpoint is ahead of the one resumed: training is
    deterministic (data order and RNG are in the checkpoint), so those steps would only be redone."""
    if not last.exists() or last.resolve() == resume.resolve():
        return
    ahead = int(load_checkpoint(last).get("step", 0))
    if ahead > step:
        tqdm.write(f"note: {last} is at step {ahead:,}, ahead of {resume} (step {step:,}): steps {step:,}-{ahead:,} "
                   f"will be trained again exactly as before; '--resume {last}' goes on from step {ahead:,}")


def _continue_log(log_path: Path, resume: Path, step: int) -> None:
    """Start a fresh run folder's log with the history of the resumed checkpoint (the log beside a
    released file, or its own run's), so that a release never replaces a long log by a short one.
    A run folder's own log drops the rows after ``step`` (training writes them again) and keeps
    one row per step (the last: older replays wrote some twice)."""
    if log_path.exists():
        header, rows = _log_rows(log_path)
        kept = {int(float(r["step"])): r for r in rows}
        kept = [kept[k] for k in sorted(kept) if k <= step]
        if len(kept) < len(rows):
            _write_rows(log_path, header, kept)
        return
    for source in (resume.with_suffix(".log.csv"), resume.parent / "log.csv"):
        if source.exists() and source.resolve() != log_path.resolve():
            header, rows = _log_rows(source)
            log_path.parent.mkdir(parents=True, exist_ok=True)
            _write_rows(log_path, header, [r for r in rows if int(float(r["step"])) <= step])
            return


def _log_rows(path: Path) -> tuple[list[str], list[dict]]:
    """A training log's header and its rows (those with a step)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = [r for r in reader if r.get("step")]
        return list(reader.fieldnames or []), rows


def _write_rows(path: Path, header: list[str], rows: list[dict]) -> None:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=header, restval="")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(path, text.getvalue())


def _append_csv(path: Path, row: dict) -> None:
    """Append a row; a row with new columns rewrites the file under the wider header."""
    header: list[str] = []
    if path.exists():
        with open(path, newline="") as f:
            header = next(csv.reader(f), [])
    if header and set(row) <= set(header):
        with open(path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=header, restval="").writerow(row)
        return
    rows = []
    if header:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dict.fromkeys([*header, *row])), restval="")
        writer.writeheader()
        writer.writerows([*rows, row])


def plot_training_curve(log: Path, png: Path) -> None:
    """Training loss, validation L2P (with the interpolation baseline) and constraint L2P
    against windows seen."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(log) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    x = [float(r["windows_seen"]) / 1000 for r in rows]

    def column(name: str) -> list[float]:
        return [float(r[name]) if r.get(name) else math.nan for r in rows]

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(15, 4))
    a.plot(x, column("loss"), label="train loss (mean since last point)")
    a.plot(x, column("val_loss"), label="validation loss")
    a.set_yscale("log")
    b.plot(x, [100 * v for v in column("val_l2p")], label="SKEL-Betweener, 5% constraints")
    b.plot(x, [100 * v for v in column("interp_l2p")], "--", label="interpolation, 5%")
    if any(r.get("val_keyframes_l2p") for r in rows):
        b.plot(x, [100 * v for v in column("val_keyframes_l2p")], label="SKEL-Betweener, keyframes only")
    b.set_ylabel("validation L2P (cm)")
    c.plot(x, [100 * v for v in column("val_constraint_l2p")], label="in-distribution (5%)")
    c.plot(x, [100 * v for v in column("val_ood_constraint_l2p")], label="OOD (1%, moved up to 28 cm)")
    c.set_ylabel("validation constraint L2P (cm)")
    c.set_yscale("log")
    for axis in (a, b, c):
        axis.set_xlabel("thousand windows seen")
        axis.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def native_bf16() -> bool:
    """Whether this CPU runs bfloat16 matrix products natively (AMX or AVX512-BF16).

    oneDNN reports bfloat16 "supported" on any AVX-512 CPU, where it is
    emulated and several times slower than float32 (docs/model.md,
    "Precision"), so the CPU's own flags decide.
    """
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False
    return bool({"amx_bf16", "avx512_bf16"} & set(flags)) and torch.backends.mkldnn.is_available()


def cpu_name() -> str:
    """The CPU's model name, as figures are reported beside it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown CPU"
