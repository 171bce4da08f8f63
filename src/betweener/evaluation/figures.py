"""The evaluation's figures (matplotlib, PNG): ``betweener eval --figures DIR``.

- ``constraint_ratio.png``: constraint L2P against the constraint ratio (5%
  in-distribution, then the 10/15/20% sweep), one line per method;
- ``window_length.png``: motion L2P against the window length, up to 240
  frames when the evaluation measured long windows;
- ``smoothness.png``: one test window's joint jerk and planted-foot speed
  frame by frame, for each model (as ``betweener inbetween`` returns it)
  and the mocap itself;
- ``trajectories.png``: the paper's Fig. 4 idea: one joint's path over a
  window, seen from above and as height over time, for the truth, each
  method and the constraint points, on in-distribution and OOD windows
  (with the eval's ``--exact``, each model also after the exact post-pass);
- ``editing.png`` (with editing models): takes edited by dragging one hand at
  one frame: the hand's height, and how far the whole pose is from the take
  frame by frame, for each editing model and for SKEL-Betweener given the
  edit alone.
"""

from __future__ import annotations

from pathlib import Path

import torch

from betweener.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from betweener.data.cache import MotionCache, WindowSampler
from betweener.evaluation.evaluate import slerp_fk, with_exact_constraints
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.models.features import initial_guess
from betweener.models.masks import Masks, keyframe_masks
from betweener.models.skel_betweener import Inputs

RATIOS = (("in-distribution", 5), ("ratio-10", 10), ("ratio-15", 15), ("ratio-20", 20))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_constraint_ratio(report: dict, png: str | Path) -> None:
    """Constraint L2P (cm) against the share of constrained entries, per method."""
    plt = _pyplot()
    res = report["results"]
    ratios = [(p, r) for p, r in RATIOS if p in res]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for method in next(iter(res.values())):
        shown = [(p, r) for p, r in ratios if method in res[p]]  # "+ exact" rows exist on Table 1's protocols only
        ax.plot([r for _, r in shown], [100 * res[p][method]["constraint_l2p"] for p, _ in shown], "o-",
                label=method)
    ax.set_xlabel("constrained entries (%)")
    ax.set_ylabel("constraint L2P (cm)")
    ax.set_title(f"{report['split']} split, {report['windows']} windows")
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def plot_window_length(report: dict, png: str | Path) -> None:
    """Motion L2P (cm) against the window length, per method (in-distribution protocol), the
    long buckets' lengths included."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    curves: dict[str, dict[str, float]] = {m: dict(v) for m, v in report["by_length"].items()}
    for bucket in report.get("long", {}).values():
        for method, by_length in bucket.get("by_length", {}).items():
            curves.setdefault(method, {}).update(by_length)
    for method, by_length in curves.items():
        frames = sorted(by_length, key=int)
        ax.plot([int(f) for f in frames], [100 * by_length[f] for f in frames], ".-", label=method, lw=1)
    ax.set_xlabel("window length (frames)")
    ax.set_ylabel("motion L2P (cm), 5% constraints")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def plot_trajectories(models: dict, cache: MotionCache, png: str | Path, joint: str = "Hand_L",
                      per_protocol: int = 2, seed: int = 0, exact: bool = False) -> None:
    """One joint's path over a few 30-frame windows: from above (x, z) and its height over time.

    Each window gets its protocol's constraints, plus position constraints on
    ``joint`` at two interior frames (moved as the protocol moves them), so
    every panel shows how each method meets a constraint on that joint.
    """
    plt = _pyplot()
    sk = cache.skeleton
    j = sk.index(joint)
    protocols = ("in-distribution", "ood")
    fig, axes = plt.subplots(2, per_protocol * len(protocols), figsize=(4.2 * per_protocol * len(protocols), 7.5),
                             squeeze=False)
    g = torch.Generator().manual_seed(seed)
    w = WindowSampler(cache, batch_size=per_protocol, min_frames=30, max_frames=30, seed=seed).sample()
    for p_i, name in enumerate(protocols):
        proto = protocol(name)
        true_rot = quaternion_to_matrix(w.rotations)
        masks, target_pos, target_rot = sample_eval_constraints(w.positions, true_rot, proto, g)
        frames = w.shape[1]
        picks = [frames // 3, 2 * frames // 3]
        position = masks.position.clone()
        position[:, picks, j] = True
        if proto.position_offset > 0:  # the forced constraints move like the protocol's own
            direction = torch.randn(w.shape[0], len(picks), 3, generator=g)
            direction = direction / direction.norm(dim=-1, keepdim=True)
            length = torch.rand(w.shape[0], len(picks), 1, generator=g) * proto.position_offset
            target_pos = target_pos.clone()
            target_pos[:, picks, j] = w.positions[:, picks, j] + direction * length
        masks = Masks(masks.keyframes, position, masks.rotation, masks.contact)
        target_q = torch.where(masks.rotation[..., None], matrix_to_quaternion(target_rot), w.rotations)
        paths = {"interpolation": initial_guess(target_pos, target_q, w.contacts, masks, sk.feet)[0],
                 "slerp-fk": slerp_fk(w, masks, sk.parents)[0]}
        inputs = Inputs(target_pos, target_q, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks)
        with torch.no_grad():
            for m_name, model in models.items():
                out = model(inputs)
                paths[m_name] = out.fk_positions
                if exact:
                    paths[f"{m_name} + exact"] = with_exact_constraints(out, w, masks, target_pos, target_rot,
                                                                        sk.parents)[0]
        for k in range(per_protocol):
            top, side = axes[0, p_i * per_protocol + k], axes[1, p_i * per_protocol + k]
            t = range(frames)
            truth = 100 * w.positions[k, :, j]
            top.plot(truth[:, 0], truth[:, 2], "k-", lw=2.5, label="ground truth")
            side.plot(t, truth[:, 1], "k-", lw=2.5)
            for m_name, pos in paths.items():
                path = 100 * pos[k, :, j].float()
                top.plot(path[:, 0], path[:, 2], ".-", label=m_name)
                side.plot(t, path[:, 1], ".-")
            given = masks.constrained().position[k, :, j].nonzero()[:, 0]
            targets = 100 * target_pos[k, given, j]
            top.plot(targets[:, 0], targets[:, 2], "*", color="deeppink", ms=14, label="constraint")
            side.plot(given, targets[:, 1], "*", color="deeppink", ms=14)
            top.set_title(f"{name}, window {k + 1}: {joint}")
            top.set_xlabel("x (cm)")
            top.set_ylabel("z (cm)")
            top.set_aspect("equal", adjustable="datalim")
            side.set_xlabel("frame")
            side.set_ylabel("height (cm)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


def plot_editing(editing_models: dict, inbetweener, cache: MotionCache, png: str | Path, joint: str = "Hand_L",
                 windows: int = 3, seed: int = 0, lift=(0.0, 0.15, 0.1)) -> None:
    """Takes (30-frame test windows, their ground truth as base motion) edited by moving ``joint``
    by ``lift`` (m) at the middle frame: top, the joint's height; bottom, the mean distance of
    all joints to the take per frame. Editing models get the take and the edit; SKEL-Betweener
    gets the edit and the take's first and last frames."""
    from betweener.models.base_motion import truth_bases, with_base
    from betweener.models.skel_betweener import constrained_inputs

    plt = _pyplot()
    j = cache.skeleton.index(joint)
    w = WindowSampler(cache, batch_size=windows, min_frames=30, max_frames=30, seed=seed + 5).sample()
    b, t, n = w.shape
    f = t // 2
    keys = keyframe_masks(b, t, n)
    position = keys.position.clone()
    position[:, f, j] = True
    masks = Masks(keys.keyframes, position, keys.rotation, keys.contact)
    target = w.positions.clone()
    target[:, f, j] += torch.tensor(lift, dtype=target.dtype)
    true_rot = quaternion_to_matrix(w.rotations)
    inputs = constrained_inputs(w, masks, target, true_rot)
    with torch.no_grad():
        paths = {name: m(with_base(inputs, truth_bases(w))).fk_positions for name, m in editing_models.items()}
        paths["SKEL-Betweener (the edit alone)"] = inbetweener(inputs).fk_positions
    fig, axes = plt.subplots(2, windows, figsize=(4.6 * windows, 7), squeeze=False)
    frames = range(t)
    for k in range(windows):
        top, bottom = axes[0, k], axes[1, k]
        top.plot(frames, 100 * w.positions[k, :, j, 1], "k-", lw=2.5, label="the take")
        for name, pos in paths.items():
            top.plot(frames, 100 * pos[k, :, j, 1].float(), ".-", label=name)
            bottom.plot(frames, 100 * (pos[k].float() - w.positions[k]).norm(dim=-1).mean(-1), ".-", label=name)
        top.plot([f], [100 * target[k, f, j, 1]], "*", color="deeppink", ms=14, label="the edit")
        bottom.axvline(f, color="deeppink", lw=1)
        top.set_title(f"take {k + 1}: {joint} moved {100 * torch.tensor(lift).norm():.0f} cm at frame {f}")
        top.set_ylabel(f"{joint} height (cm)")
        bottom.set_ylabel("mean joint distance to the take (cm)")
        bottom.set_xlabel("frame")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)


@torch.no_grad()
def plot_smoothness(inbetweeners: dict, twostage: dict, cache: MotionCache, png: str | Path, seed: int = 0,
                    frames: int = 30) -> None:
    """Jerk (cm/frame^3, mean over joints) and each foot's speed while the mocap's foot is planted
    (cm/frame), frame by frame over one test window with 5% constraints: each rig (the product's
    motion), each TwoStage model and the mocap."""
    from betweener.evaluation.evaluate import product_motion

    plt = _pyplot()
    sampler = WindowSampler(cache, batch_size=8, min_frames=frames, max_frames=frames, seed=seed + 3)
    w = sampler.sample()
    pick = int(w.contacts[:, :, list(cache.skeleton.feet)].sum((1, 2)).argmax())  # the window with most contact
    w = type(w)(*(getattr(w, f)[pick:pick + 1] for f in ("local_rotations", "root_positions", "positions",
                                                         "rotations", "contacts", "offsets")))
    true_rot = quaternion_to_matrix(w.rotations)
    masks, target_pos, target_rot = sample_eval_constraints(w.positions, true_rot, protocol("in-distribution"),
                                                            torch.Generator().manual_seed(seed))
    motions = {"mocap": w.positions.double()}
    for name, inbetweener in inbetweeners.items():
        motions[name] = product_motion(inbetweener, w, masks, target_pos, target_rot)[0]
    target_q = torch.where(masks.rotation[..., None], matrix_to_quaternion(target_rot), w.rotations)
    for name, model in twostage.items():
        motions[name] = model(Inputs(target_pos, target_q, w.contacts, w.local_rotations, w.root_positions,
                                     w.offsets, masks)).fk_positions.double()
    feet = list(cache.skeleton.feet)
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for name, p in motions.items():
        p = p[0]
        jerk = 100 * (p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3]).norm(dim=-1).mean(-1)          # (T-3,)
        a.plot(range(2, frames - 1), jerk, "-" if name != "mocap" else "k-", lw=2 if name == "mocap" else 1,
               label=name)
        step = 100 * (p[1:, feet] - p[:-1, feet])[..., [0, 2]].norm(dim=-1)                        # (T-1, F)
        planted = (w.contacts[0, 1:, feet] > 0.5) & (w.contacts[0, :-1, feet] > 0.5)
        speed = torch.where(planted, step, torch.full_like(step, float("nan")))
        b.plot(range(1, frames), speed[:, 0], "-" if name != "mocap" else "k-", lw=2 if name == "mocap" else 1,
               label=f"{name}")
    a.set_ylabel("jerk (cm/frame^3)\nmean over joints")
    b.set_ylabel("left foot speed (cm/frame)\nwhile planted")
    b.set_xlabel("frame")
    a.legend(fontsize=8)
    a.set_title(f"one {cache.split} window, 5% constraints")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def write_figures(report: dict, models: dict, cache: MotionCache, folder: str | Path, seed: int = 0,
                  exact: bool = False, editing_models: dict | None = None) -> list[Path]:
    """All the figures into ``folder`` (editing.png with ``editing_models``); returns their paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    from betweener.models.skel_betweener import SkelBetweener
    from betweener.rig.inference import Inbetweener

    paths = [folder / "constraint_ratio.png", folder / "window_length.png", folder / "trajectories.png",
             folder / "smoothness.png"]
    plot_constraint_ratio(report, paths[0])
    plot_window_length(report, paths[1])
    plot_trajectories(models, cache, paths[2], seed=seed, exact=exact)
    inbetweeners = {n: Inbetweener(m, cache.skeleton) for n, m in models.items() if isinstance(m, SkelBetweener)}
    plot_smoothness(inbetweeners, {n: m for n, m in models.items() if n not in inbetweeners}, cache, paths[3], seed=seed)
    if editing_models:
        paths.append(folder / "editing.png")
        plot_editing(editing_models, next(iter(models.values())), cache, paths[-1], seed=seed)
    return paths
