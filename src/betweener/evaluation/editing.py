"""Evaluating SKEL-Betweener* (section 4, Table 2 of the editing evaluation).

The editing model is SKEL-Betweener with its node states initialised from a
*base motion* instead of the interpolated guess (models/base_motion.py).
Edits are drags of sparse positions away from a base motion; what is
measured is how well they are met and how much of the base motion the frames
far from every edit keep (:func:`preservation`).
"""

from __future__ import annotations

import torch

from betweener.core.rotations import quaternion_to_matrix
from betweener.models.base_motion import base_from_model, edit_distance, truth_bases, with_base
from betweener.models.masks import Masks, position_set


def far_frames(masks: Masks, k: int) -> torch.Tensor:
    """(B, T) bool: interior frames farther than k frames from every sparse constraint (where the
    editing benchmark measures preservation)."""
    far = edit_distance(masks) > k
    far[:, [0, -1]] = False
    return far


def preservation(positions: torch.Tensor, base_positions: torch.Tensor, far: torch.Tensor) -> tuple[float, int]:
    """Sum and count of the per-joint distance (m) of ``positions`` to the base motion's on ``far`` frames."""
    err = (positions.double() - base_positions.double()).norm(dim=-1)                 # (B, T, J)
    mask = far[..., None].expand_as(err)
    return float(err[mask].sum()), int(mask.sum())


# ---- evaluation (betweener eval with an editing checkpoint) ----------------------------------

EDIT_FRAMES, EDIT_JOINTS = 2, 4   # the editing benchmark's edits: frames per window, joints per frame
FAR = 4                           # preservation is measured on frames farther than this from every edit
BASE_RATIO = 0.05                 # set A, which makes the base motion: the in-distribution ratio


def edit_masks(keys: Masks, generator: torch.Generator) -> Masks:
    """The benchmark's edits (set B): EDIT_FRAMES distinct interior frames per window, position
    constraints on EDIT_JOINTS distinct random joints at each; keyframes as in ``keys``."""
    b, t, j = keys.position.shape
    frames = torch.rand(b, t - 2, generator=generator).argsort(dim=1)[:, :EDIT_FRAMES] + 1      # (B, E)
    joints = torch.rand(b, EDIT_FRAMES, j, generator=generator).argsort(dim=2)[..., :EDIT_JOINTS]  # (B, E, K)
    edits = torch.zeros(b, t, j, dtype=torch.bool)
    rows = torch.arange(b)[:, None, None]
    edits[rows, frames[..., None], joints] = True
    full = keys.keyframes[..., None].expand(b, t, j)
    return Masks(keys.keyframes, full | edits, full.clone(), full.clone())


def drag(positions: torch.Tensor, edits: torch.Tensor, max_offset: float, generator: torch.Generator) -> torch.Tensor:
    """Edit values moved off the motion as a drag moves them: the edited joints of a frame
    together, by one offset per frame (uniform direction, length uniform in [0, max_offset] m),
    so that an edit never asks two joints of a frame to pull apart.

    positions (B, T, J, 3), edits (B, T, J) bool -> (B, T, J, 3), equal to positions off the edits.
    """
    b, t = positions.shape[:2]
    direction = torch.randn(b, t, 1, 3, generator=generator, dtype=positions.dtype)
    direction = direction / direction.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    length = torch.rand(b, t, 1, 1, generator=generator, dtype=positions.dtype) * max_offset
    return positions + torch.where(edits[..., None], direction * length, torch.zeros_like(positions))


@torch.no_grad()
def evaluate_editing(editing_models: dict, inbetweener, batches: list, skeleton, seed: int) -> dict:
    """Table 2's SKEL-Betweener* row and the editing benchmark, on the evaluation's windows.

    - ``table2``: each editing model given the ground truth as its base motion and the keyframes
      alone (0% constraints): motion L2P / GeoR against the ground truth.
    - ``benchmark``, three kinds of edit. "truth" and "moved": the inbetweening model makes a
      base motion from set A (5% of the positions, from the ground truth), and set B
      (edit_masks) edits it with values from the ground truth ("truth": the ground truth is
      the edited motion) or dragged by up to 28 cm ("moved", see drag). "take": the ground
      truth itself is the base motion (an imported take), dragged by set B. Methods: the
      base motion unchanged; each editing model (base motion + B); the inbetweening model
      given A and B, and given B alone. Metrics pooled over the windows: constraint L2P on B,
      L2P to the ground truth, foot skating, jerk, and ``preservation``: the mean distance to
      the base motion on frames farther than FAR frames from every edit.
    """
    from betweener.evaluation.metrics import MetricTotals
    from betweener.evaluation.protocols import PROTOCOLS
    from betweener.models.masks import keyframe_masks
    from betweener.models.skel_betweener import constrained_inputs, inputs_from_windows

    g = torch.Generator().manual_seed(seed * 100 + 60)
    feet = skeleton.feet
    table2 = {n: MetricTotals() for n in editing_models}
    kinds = ("truth", "moved", "take")
    methods = ["base motion", *editing_models, "SKEL-Betweener (A + B)", "SKEL-Betweener (B)"]
    totals = {k: {m: MetricTotals() for m in methods} for k in kinds}
    kept = {k: {m: [0.0, 0] for m in methods} for k in kinds}
    for w in batches:
        b, t, j = w.shape
        true_rot = quaternion_to_matrix(w.rotations)
        keys = keyframe_masks(b, t, j)
        for name, model in editing_models.items():
            out = model(with_base(inputs_from_windows(w, keys), truth_bases(w)))
            table2[name].add(out.fk_positions, out.fk_rotations, w.positions, true_rot, keys)
        masks_a = position_set(keys.keyframes, j, BASE_RATIO, g)
        made = base_from_model(inbetweener, inputs_from_windows(w, masks_a))
        masks_b = edit_masks(keys, g)
        union = Masks(keys.keyframes, masks_a.position | masks_b.position, keys.rotation, keys.contact)
        far = far_frames(masks_b, FAR)
        moved = drag(w.positions, masks_b.constrained().position, PROTOCOLS["ood"].position_offset, g)
        for kind, target, base in (("truth", w.positions, made), ("moved", moved, made),
                                   ("take", moved, truth_bases(w))):
            preds = {"base motion": (base[0], quaternion_to_matrix(base[1]))}
            for name, model in editing_models.items():
                out = model(with_base(constrained_inputs(w, masks_b, target, true_rot), base))
                preds[name] = (out.fk_positions, out.fk_rotations)
            for name, masks in (("SKEL-Betweener (A + B)", union), ("SKEL-Betweener (B)", masks_b)):
                out = inbetweener(constrained_inputs(w, masks, target, true_rot))
                preds[name] = (out.fk_positions, out.fk_rotations)
            for name, (pos, rot) in preds.items():
                totals[kind][name].add(pos, rot, w.positions, true_rot, masks_b, target, true_rot,
                                       true_contacts=w.contacts, feet=feet)
                s, c = preservation(pos, base[0], far)
                kept[kind][name] = [kept[kind][name][0] + s, kept[kind][name][1] + c]
    bench = {}
    for kind in kinds:
        bench[kind] = {}
        for name in methods:
            r = totals[kind][name].result()
            s, c = kept[kind][name]
            bench[kind][name] = {"constraint_l2p": r["constraint_l2p"], "l2p": r["l2p"], "geor": r["geor"],
                                 "foot_skating": r["foot_skating"], "jerk": r["jerk"],
                                 "preservation": s / c if c else float("nan"), "preservation_entries": c}
    return {"table2": {n: {"l2p": t.result()["l2p"], "geor": t.result()["geor"]} for n, t in table2.items()},
            "benchmark": bench,
            "protocol": {"base_ratio": BASE_RATIO, "edit_frames": EDIT_FRAMES, "edit_joints": EDIT_JOINTS,
                         "far": FAR, "moved_up_to_m": PROTOCOLS["ood"].position_offset}}


def editing_tables(editing: dict) -> list[str]:
    """Markdown lines: Table 2's SKEL-Betweener* rows and the editing benchmark."""
    p = editing["protocol"]
    lines = ["", "**Table 2, SKEL-Betweener\\*.** Given the ground truth as base motion and the keyframes "
             "alone (0% constraints): motion L2P / GeoR.", "", "| model | L2P | GeoR |", "| --- | --- | --- |"]
    lines += [f"| {n} | {v['l2p']:.4f} | {v['geor']:.4f} |" for n, v in editing["table2"].items()]
    lines += ["", f"**Editing benchmark.** Base motion: SKEL-Betweener given {100 * p['base_ratio']:.0f}% of the "
              "positions (set A), or the ground truth itself (\"take\"). Edits (set B): positions of "
              f"{p['edit_joints']} joints at {p['edit_frames']} frames per window, from the ground truth "
              f"(\"truth\") or dragged together by up to {100 * p['moved_up_to_m']:.0f} cm (\"moved\", \"take\"). "
              f"Preservation: mean distance (m) to the base motion on frames more than {p['far']} frames from "
              "every edit (lower keeps more of it).", "",
              "| edits | method | constraint L2P | L2P to truth | preservation | foot skating | jerk |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for kind, by_method in editing["benchmark"].items():
        for name, r in by_method.items():
            lines.append(f"| {kind} | {name} | {r['constraint_l2p']:.4f} | {r['l2p']:.4f} | "
                         f"{r['preservation']:.4f} | {r['foot_skating']:.4f} | {r['jerk']:.4f} |")
    return lines
