"""The standard LAFAN1 transition benchmark: ``betweener eval --protocol lafan1``.

Harvey et al. 2020, "Robust Motion In-betweening" (SIGGRAPH), and the
benchmark code of the Ubisoft La Forge ``ubisoft-laforge-animation-dataset``
repository define the numbers that the LAFAN1 in-betweening literature
reports (RMI, TwoStage of Qin et al. 2022, and later work). This module
recomputes them, for the zero-velocity and interpolation baselines and for
any checkpoint, on a cache made by ``betweener prepare lafan1``. LAFAN1 is
not bundled: get it from Ubisoft La Forge, then run
``betweener prepare lafan1 --source DIR --out data/lafan1``.

**Published LAFAN1 figures are comparable only through this mode.** The
L2Q / L2P / NPSS tables of Harvey et al. and of the work that reports on
their benchmark (e.g. TwoStage, Qin et al. 2022, whose L2P at 30 frames is
such a figure) use these windows and these definitions: their L2P is a
z-scored, unitless number, not meters, and L2Q a chordal quaternion
distance, not an angle. The L2P / GeoR of the project's own protocol
(``betweener eval`` without ``--protocol lafan1``, contracts.md) and of the
SKEL-Betweener paper's Table 1 (e.g. its Lafan1 TwoStage L2P 0.055) are
meters and radians on 10-30 frame windows with sparse constraints: other
metrics on other windows.

Definitions followed (facts of the reference code; this is our own code):

- Sets. Test: the subject5 takes (the cache's ``test`` split). Training,
  for the statistics only: subjects 1-4, i.e. the cache's ``train`` *and*
  ``validation`` splits (``prepare`` holds every tenth of those takes out
  for validation; the benchmark's training set is all of them).
- Windows (``get_lafan1_set``): per take, windows of ``window`` frames
  starting at ``i = 0, offset, 2 offset, ...`` while ``i + window < T``
  (strictly), i.e. ``floor((T - window - 1) / offset) + 1`` windows when
  ``T > window``, else none. Test: 65 frames every 40; statistics: 50 every
  20. Each window is moved so that the mean over *all its frames* of the
  root's X and Z is 0 (height kept), then turned about Y so that the root's
  local +Y axis at frame 9 (the last context frame), projected on the
  ground, points along +X (``rotate_at_frame``; LAFAN1's Hips +Y points
  forward).
- Transitions: 10 context frames (0-9), ``n`` in 5, 15, 30, 45 transition
  frames (10 .. 9+n), the target keyframe at 10+n; frames after it unused.
  Every length uses the same windows.
- Statistics (``get_train_stats``): global positions of the statistics
  windows in their window frame, flattened to J*3 features; mean and
  (population) standard deviation of each feature over all windows and
  frames. Only the standard deviation matters: the mean cancels in the
  differences below.
- L2Q: global quaternions (w, x, y, z) of every joint; per (window,
  transition frame), the Euclidean norm over all joints and components of
  prediction minus truth; averaged over transition frames and windows.
  Quaternions lie on one hemisphere over time: the reference takes the
  quaternions of each take continuous over time (``remove_quat_discontinuities``)
  before forward kinematics; here every sequence (truth, and each method's
  context frames followed by its transition) is made continuous from the
  first frame of the window, so both share the sign of frame 9.
- L2P: global positions in the window frame, z-scored per feature with the
  statistics' mean and std; per (window, transition frame) the Euclidean
  norm over the J*3 features of prediction minus truth; averaged as L2Q.
- NPSS (``fast_npss``): on the transition frames' global quaternions
  flattened to (windows, n, J*4): for each (window, feature) the power
  spectra ``Re(FFT)^2`` over time of truth and prediction, normalised to sum
  1, their earth mover's distance (L1 norm of the difference of cumulative
  sums), averaged with the truth's total power as weights (``metrics.npss``,
  which squares the *real part* of the Fourier coefficients as the
  reference does).
- Baselines: zero-velocity, the last context frame (its root position and
  local rotations) held over the transition; interpolation, the root
  position lerped and every local rotation (root included) slerped along
  the shorter arc (a plain lerp where ``1 - |dot| < 0.01``) between frame
  9 and the target, with weights ``linspace(0, 1, n + 2)[1:-1]``, then forward
  kinematics.
- Models: given frame 9 and the target as the two keyframes of a window of
  ``n + 2`` frames (optionally the last ``k`` context frames as keyframes,
  a window of ``n + k + 1``; models are trained with two), canonicalised
  as the model was trained and as ``Inbetweener.run`` does (the first
  keyframe's root over the origin, facing +Z), with only the keyframes
  given (the other entries of ``Inputs`` blanked), and their
  ``fk_positions`` / ``fk_rotations`` turned back to the world and then into
  the benchmark's window frame. Keyframe contact labels are the cache's, as
  in ``betweener eval``.

Differences that do not change the numbers on LAFAN1: bone offsets are each
take's own (LAFAN1's are the same in every take; the reference uses those
of its first training window), and lengths are in meters (the z-score is
unit-free).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import torch
from tqdm import tqdm

from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import matrix_to_quaternion, quaternion_apply, quaternion_normalize, quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.data.windows import facing_turn, yaw_matrix
from betweener.evaluation.metrics import continuous_quaternions, npss
from betweener.models.masks import keyframe_masks
from betweener.models.skel_betweener import Inputs, Outputs

PROTOCOL = "lafan1"
TRANSITIONS = (5, 15, 30, 45)
N_PAST = 10                          # context frames; the last one (9) is the first keyframe
TEST_WINDOW, TEST_OFFSET = 65, 40
STATS_WINDOW, STATS_OFFSET = 50, 20
STATS_SPLITS = ("train", "validation")  # subjects 1-4
BASELINES = ("zero-velocity", "interpolation")
METRICS = ("l2q", "l2p", "npss")
LABELS = {"l2q": "L2Q", "l2p": "L2P", "npss": "NPSS"}

Model = Callable[[Inputs], Outputs]


# ---- windows and frames --------------------------------------------------------

def window_count(frames: int, window: int = TEST_WINDOW, offset: int = TEST_OFFSET) -> int:
    """How many windows the reference cuts from a take of ``frames`` frames."""
    return (frames - window - 1) // offset + 1 if frames > window else 0


def window_starts(cache: MotionCache, window: int, offset: int, takes: Sequence[str] | None = None) -> torch.Tensor:
    """First frames (indices into the split, take by take) of every reference window."""
    starts = []
    for k, (start, length) in enumerate(zip(cache.take_starts.tolist(), cache.take_lengths.tolist())):
        if takes is not None and cache.take_names[k] not in takes:
            continue
        starts += [start + i for i in range(0, window_count(length, window, offset) * offset, offset)]
    return torch.tensor(starts, dtype=torch.long)


def benchmark_frames(cache: MotionCache, starts: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference's window frame for windows at ``starts`` (W,): the centre (W, 3)
    (mean root X and Z over the window, height 0) and the turn (W, 3, 3) that takes
    the root's +Y axis at frame ``N_PAST - 1``, on the ground, to +X.
    Window-frame coordinates are ``turn @ (p - centre)``."""
    idx = starts[:, None] + torch.arange(window)
    root = cache.root_positions[idx].double()                                 # (W, L, 3)
    centre = root.mean(dim=1) * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    forward = quaternion_apply(cache.rotations[starts + N_PAST - 1, 0].double(), up)  # (W, 3)
    return centre, yaw_matrix(torch.atan2(forward[:, 2], forward[:, 0]))


def _to_frame(pos: torch.Tensor, rot: torch.Tensor, centre: torch.Tensor, turn: torch.Tensor):
    """World positions (W, T, J, 3) and orientations (W, T, J, 3, 3) -> window frame."""
    pos = torch.einsum("wab,wtjb->wtja", turn, pos.double() - centre[:, None, None])
    rot = torch.einsum("wab,wtjbc->wtjac", turn, rot.double())
    return pos, rot


# ---- statistics ----------------------------------------------------------------

@dataclass
class Stats:
    """Mean and std (J*3,) of global positions over the statistics windows."""

    mean: torch.Tensor
    std: torch.Tensor
    windows: int
    splits: tuple[str, ...]

    def to_dict(self) -> dict:
        return {"splits": list(self.splits), "windows": self.windows, "window": STATS_WINDOW,
                "offset": STATS_OFFSET, "x_mean": self.mean.tolist(), "x_std": self.std.tolist()}


def train_stats(caches: Sequence[MotionCache], chunk: int = 512) -> Stats:
    """``get_train_stats``: per-feature mean and population std of the window-frame
    global positions of every 50-frame window (every 20 frames) of ``caches``."""
    total, total_sq, count, windows = 0.0, 0.0, 0, 0
    for cache in caches:
        starts = window_starts(cache, STATS_WINDOW, STATS_OFFSET)
        windows += len(starts)
        for s in starts.split(chunk):
            idx = s[:, None] + torch.arange(STATS_WINDOW)
            centre, turn = benchmark_frames(cache, s, STATS_WINDOW)
            pos = torch.einsum("wab,wtjb->wtja", turn, cache.positions[idx].double() - centre[:, None, None])
            flat = pos.reshape(-1, pos.shape[2] * 3)
            total = total + flat.sum(0)
            total_sq = total_sq + (flat * flat).sum(0)
            count += len(flat)
    if not count:
        raise ValueError("no statistics windows: the train/validation splits hold no take of more than "
                         f"{STATS_WINDOW} frames")
    mean = total / count
    std = (total_sq / count - mean * mean).clamp(min=0).sqrt()
    return Stats(mean, std, windows, tuple(c.split for c in caches))


# ---- metrics -------------------------------------------------------------------

@dataclass
class _Totals:
    sums: dict = field(default_factory=lambda: dict.fromkeys(METRICS, 0.0))
    counts: dict = field(default_factory=lambda: dict.fromkeys(METRICS, 0.0))

    def result(self) -> dict:
        return {m: self.sums[m] / self.counts[m] if self.counts[m] else math.nan for m in METRICS}


def _add(totals: _Totals, pos, quat, true_pos, true_quat, std) -> None:
    """Transition frames only: positions (B, n, J, 3), quaternions (B, n, J, 4) in the window frame."""
    b, n = pos.shape[:2]
    dz = (pos - true_pos).reshape(b, n, -1) / std                              # z-score: the mean cancels
    totals.sums["l2p"] += float(dz.norm(dim=-1).sum())
    totals.sums["l2q"] += float((quat - true_quat).reshape(b, n, -1).norm(dim=-1).sum())
    totals.counts["l2p"] += b * n
    totals.counts["l2q"] += b * n
    s, w = npss(quat.reshape(b, n, -1), true_quat.reshape(b, n, -1))
    totals.sums["npss"] += s
    totals.counts["npss"] += w


# ---- methods -------------------------------------------------------------------

def slerp_shorter(q0: torch.Tensor, q1: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """The reference ``quat_slerp`` (shorter arc; lerp where 1 - |dot| < 0.01), normalised.
    q0, q1: (..., 4); w: (S,) weights -> (S, ..., 4)."""
    q0, q1 = quaternion_normalize(q0), quaternion_normalize(q1)
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs()
    w = w.view(-1, *([1] * q0.dim()))
    omega = torch.arccos(dot.clamp(max=1.0))
    linear = (1.0 - dot) < 0.01
    sin = torch.sin(omega).clamp(min=1e-12)
    a0 = torch.where(linear, 1.0 - w, torch.sin((1.0 - w) * omega) / sin)
    a1 = torch.where(linear, w, torch.sin(w * omega) / sin)
    return quaternion_normalize(a0 * q0 + a1 * q1)


def _baselines(cache: MotionCache, starts: torch.Tensor, n: int) -> dict:
    """World-frame transition positions (B, n, J, 3) and orientations (B, n, J, 3, 3) of the baselines."""
    sk = cache.skeleton
    last, target = starts + N_PAST - 1, starts + N_PAST + n
    zero_pos = cache.positions[last].double()[:, None].expand(-1, n, -1, -1)
    zero_rot = quaternion_to_matrix(cache.rotations[last].double())[:, None].expand(-1, n, -1, -1, -1)
    w = torch.linspace(0.0, 1.0, n + 2, dtype=torch.float64)[1:-1]             # (n,)
    r0, r1 = cache.root_positions[last].double(), cache.root_positions[target].double()
    root = (r0[:, None] + w[None, :, None] * (r1 - r0)[:, None])               # (B, n, 3)
    local = slerp_shorter(cache.local_rotations[last].double(), cache.local_rotations[target].double(), w)
    local = local.transpose(0, 1)                                              # (B, n, J, 4)
    offsets = cache.take_offsets[cache.frame_take[starts]].double()[:, None]  # (B, 1, J, 3)
    rot, pos = forward_kinematics(quaternion_to_matrix(local), root, offsets, sk.parents)
    return {"zero-velocity": (zero_pos, zero_rot), "interpolation": (pos, rot)}


def _model_prediction(model: Model, cache: MotionCache, starts: torch.Tensor, n: int, context: int):
    """World-frame transition (B, n, J, 3), (B, n, J, 3, 3) of a model given the last ``context``
    context frames and the target as keyframes, on canonical windows."""
    sk = cache.skeleton
    first = starts + N_PAST - context
    frames = context + n + 1
    w = cache.windows(first, frames)                                            # canonical, as in training
    b, t, j = w.shape
    masks = keyframe_masks(b, t, j, keyframes=[*range(context), t - 1])
    key = masks.keyframes                                                       # (B, T)
    ident = torch.tensor([1.0, 0.0, 0.0, 0.0])
    k3, k4 = key[..., None, None], key[..., None, None]
    inputs = Inputs(
        positions=torch.where(k3, w.positions, torch.zeros(())),
        rotations=torch.where(k4, w.rotations, ident),
        contacts=torch.where(key[..., None], w.contacts, torch.zeros(())),
        local_rotations=torch.where(k4, w.local_rotations, ident),
        root_positions=torch.where(key[..., None], w.root_positions, torch.zeros(())),
        offsets=w.offsets, masks=masks)
    out = model(inputs)
    pos_c = out.fk_positions[:, context:context + n].double().cpu()
    rot_c = out.fk_rotations[:, context:context + n].double().cpu()
    # the canonical frame of the window (data.canonicalize): p_c = turn (p - origin), R_c = turn R
    yaw = facing_turn(cache.positions[first].double(), cache.rotations[first, 0].double(), sk)
    turn = yaw_matrix(yaw)                                                      # (B, 3, 3)
    origin = cache.root_positions[first].double() * torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    pos = torch.einsum("wba,wtjb->wtja", turn, pos_c) + origin[:, None, None]
    rot = torch.einsum("wba,wtjbc->wtjac", turn, rot_c)
    return pos, rot


# ---- the benchmark -------------------------------------------------------------

def load_caches(folder: str | Path) -> tuple[MotionCache, list[MotionCache]]:
    """The test split and the statistics splits of a LAFAN1 cache."""
    folder = Path(folder)
    index_path = folder / "index.json"
    if not index_path.exists():
        raise FileNotFoundError(f"{folder}: no index.json; LAFAN1 is not bundled: run "
                                f"'betweener prepare lafan1 --source DIR --out {folder}' first")
    dataset = json.loads(index_path.read_text()).get("dataset")
    if dataset != "lafan1":
        raise ValueError(f"{folder} holds '{dataset}', not LAFAN1; the lafan1 protocol needs a cache made by "
                         "'betweener prepare lafan1' (e.g. --data data/lafan1)")
    return MotionCache(folder, "test"), [MotionCache(folder, s) for s in STATS_SPLITS]


@torch.no_grad()
def benchmark(models: dict[str, Model], test: MotionCache, stats: Stats, transitions=TRANSITIONS,
              context: int = 1, batch: int = 64, takes: Sequence[str] | None = None,
              progress: bool = True) -> dict:
    """L2Q, L2P and NPSS per method and transition length (see the module docstring).

    Args:
        models: name -> callable Inputs -> Outputs on the cache's skeleton.
        test: the test split (subject5); stats: from :func:`train_stats`.
        context: context frames given to the models as keyframes (1: frame 9 only).
        takes: restrict to these test take names (default: all).
    """
    if not 1 <= context <= N_PAST:
        raise ValueError(f"context must be 1..{N_PAST}, got {context}")
    starts = window_starts(test, TEST_WINDOW, TEST_OFFSET, takes)
    if not len(starts):
        raise ValueError(f"no test windows: no test take has more than {TEST_WINDOW} frames")
    methods = [*BASELINES, *models]
    totals = {n: {m: _Totals() for m in methods} for n in transitions}
    std = stats.std.clamp(min=1e-12)
    chunks = list(starts.split(batch))
    bar = tqdm(total=len(chunks) * len(transitions), desc="eval lafan1", unit="batch", disable=not progress)
    for s in chunks:
        centre, turn = benchmark_frames(test, s, TEST_WINDOW)
        span = N_PAST + max(transitions) + 1
        idx = s[:, None] + torch.arange(span)
        true_pos, true_rot = _to_frame(test.positions[idx], quaternion_to_matrix(test.rotations[idx]), centre, turn)
        true_quat = continuous_quaternions(matrix_to_quaternion(true_rot))      # (B, span, J, 4)
        context_quat = true_quat[:, :N_PAST]
        for n in transitions:
            predictions = _baselines(test, s, n)
            for name, model in models.items():
                predictions[name] = _model_prediction(model, test, s, n, context)
            gt_pos, gt_quat = true_pos[:, N_PAST:N_PAST + n], true_quat[:, N_PAST:N_PAST + n]
            for name, (pos, rot) in predictions.items():
                pos, rot = _to_frame(pos, rot, centre, turn)
                quat = continuous_quaternions(torch.cat([context_quat, matrix_to_quaternion(rot)], 1))[:, N_PAST:]
                _add(totals[n][name], pos, quat, gt_pos, gt_quat, std)
            bar.update()
    bar.close()
    results = {m: {k: {} for k in METRICS} for m in methods}
    for n in transitions:
        for m in methods:
            for k, v in totals[n][m].result().items():
                results[m][k][str(n)] = v
    return {"protocol": PROTOCOL, "windows": len(starts), "window": TEST_WINDOW, "offset": TEST_OFFSET,
            "context_frames": N_PAST, "model_context_keyframes": context, "transitions": list(transitions),
            "takes": sorted({test.take_names[int(k)] for k in test.frame_take[starts]}),
            "stats": stats.to_dict(), "results": results}


def markdown_table(report: dict) -> str:
    """Rows: methods; columns: L2Q, L2P and NPSS at each transition length (Harvey et al.'s table)."""
    ns = [str(n) for n in report["transitions"]]
    head = [f"{LABELS[k]} {n}" for k in METRICS for n in ns]
    lines = [f"LAFAN1 transition benchmark (Harvey et al. 2020): {report['windows']} test windows of "
             f"{report['window']} frames every {report['offset']} (subject5), {report['context_frames']} context "
             f"frames; L2P z-scored with subjects 1-4 statistics ({report['stats']['windows']} windows). "
             "Lower is better.", "",
             "| method | " + " | ".join(head) + " |", "| --- | " + " | ".join("---" for _ in head) + " |"]
    for m, res in report["results"].items():
        cells = [f"{res[k][n]:.4f}" if k == "npss" else f"{res[k][n]:.3f}" for k in METRICS for n in ns]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(report: dict, out: str | Path) -> None:
    """JSON at ``out`` and the Markdown table beside it (.md)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    out.with_suffix(".md").write_text(markdown_table(report))


def run_cli(args) -> int:
    """``betweener eval --protocol lafan1``: baselines plus each --checkpoint (no default model)."""
    import sys

    from betweener.models.registry import load_model

    if len(args.protocol) > 1:
        print("error: --protocol lafan1 runs alone (the other protocols use other windows and metrics)",
              file=sys.stderr)
        return 2
    try:
        test, stat_caches = load_caches(args.data)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    models = {}
    for path in args.checkpoint or []:
        model, skeleton, _ = load_model(path)
        if list(skeleton.joints) != list(test.skeleton.joints) or list(skeleton.parents) != list(test.skeleton.parents):
            print(f"error: {path} was trained on another skeleton ({len(skeleton.joints)} joints), "
                  "not LAFAN1's", file=sys.stderr)
            return 2
        models[Path(path).stem] = model
    stats = train_stats(stat_caches)
    del stat_caches  # subjects 1-4 are needed for the statistics only
    report = benchmark(models, test, stats, progress=not args.quiet)
    if args.out:
        write_report(report, args.out)
    print(markdown_table(report))
    return 0
