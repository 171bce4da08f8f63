"""The evaluation's figures (matplotlib, PNG): ``betweener eval --figures DIR``.

- ``constraint_ratio.png``: constraint L2P against the constraint ratio (5%
  in-distribution, then the 10/15/20% sweep), one line per method;
- ``window_length.png``: motion L2P against the window length;
- ``trajectories.png``: the paper's Fig. 4 idea: one joint's path over a
  window, seen from above and as height over time, for the truth, each
  method and the constraint points, on in-distribution and OOD windows
  (with the eval's ``--exact``, each model also after the exact post-pass).
"""

from __future__ import annotations

from pathlib import Path

import torch

from .constraints import Masks, protocol, sample_eval_constraints
from .data import MotionCache, WindowSampler, initial_guess
from .evaluate import slerp_fk, with_exact_constraints
from .model import Inputs
from .rotations import matrix_to_quaternion, quaternion_to_matrix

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
    """Motion L2P (cm) against the window length, per method (in-distribution protocol)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for method, by_length in report["by_length"].items():
        frames = sorted(by_length, key=int)
        ax.plot([int(f) for f in frames], [100 * by_length[f] for f in frames], "o-", label=method)
    ax.set_xlabel("window length (frames)")
    ax.set_ylabel("motion L2P (cm), 5% constraints")
    ax.legend()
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


def write_figures(report: dict, models: dict, cache: MotionCache, folder: str | Path, seed: int = 0,
                  exact: bool = False) -> list[Path]:
    """All three figures into ``folder``; returns their paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "constraint_ratio.png", folder / "window_length.png", folder / "trajectories.png"]
    plot_constraint_ratio(report, paths[0])
    plot_window_length(report, paths[1])
    plot_trajectories(models, cache, paths[2], seed=seed, exact=exact)
    return paths
