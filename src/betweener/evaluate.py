"""Evaluation on fixed windows (contracts.md protocol): ``betweener eval``.

Every method sees the same windows and the same constraints per protocol:
windows drawn with a fixed seed from a split (lengths uniform in 10-30, one
length per batch), constraints from constraints.PROTOCOLS with a fixed seed
per protocol. Methods: the model(s) and per-joint interpolation of the known
values (lerp positions, slerp orientations). Metrics are pooled over all
evaluated entries (metrics.py).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from tqdm import tqdm

from .constraints import protocol, sample_eval_constraints
from .data import MotionCache, WindowSampler, initial_guess
from .metrics import MetricTotals
from .model import Inputs, SkelBetweener
from .rotations import matrix_to_quaternion, quaternion_to_matrix

DEFAULT_PROTOCOLS = ("in-distribution", "ratio-0", "ood")


def fixed_windows(cache: MotionCache, windows: int, seed: int, batch: int = 50) -> list:
    """ceil(windows / batch) batches of canonical windows, the same for a given seed."""
    sampler = WindowSampler(cache, batch_size=batch, seed=seed)
    return [sampler.sample() for _ in range(math.ceil(windows / batch))]


@torch.no_grad()
def evaluate(models: dict[str, SkelBetweener], cache: MotionCache, windows: int = 1000, seed: int = 0,
             protocols=DEFAULT_PROTOCOLS, progress: bool = True) -> dict:
    """{protocol: {method: {metric: value}}} on fixed windows of ``cache``."""
    batches = fixed_windows(cache, windows, seed)
    feet = cache.skeleton.feet
    results = {}
    for p_i, name in enumerate(protocols):
        proto = protocol(name)
        g = torch.Generator().manual_seed(seed * 100 + p_i)
        totals = {m: MetricTotals() for m in ["interpolation", *models]}
        for w in tqdm(batches, desc=f"eval {name}", disable=not progress):
            true_rot = quaternion_to_matrix(w.rotations)
            masks, target_pos, target_rot = sample_eval_constraints(w.positions, true_rot, proto, g)
            target_q = torch.where(masks.rotation[..., None], matrix_to_quaternion(target_rot), w.rotations)
            pos0, rot0, _ = initial_guess(target_pos, target_q, w.contacts, masks, feet)
            totals["interpolation"].add(pos0, quaternion_to_matrix(rot0), w.positions, true_rot, masks,
                                        target_pos, target_rot)
            inputs = Inputs(target_pos, target_q, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks)
            for m_name, model in models.items():
                out = model(inputs)
                totals[m_name].add(out.fk_positions, out.fk_rotations, w.positions, true_rot, masks,
                                   target_pos, target_rot)
        results[name] = {m: t.result() for m, t in totals.items()}
    return {"windows": len(batches) * batches[0].shape[0], "seed": seed, "split": cache.split, "results": results}


def markdown_table(report: dict) -> str:
    """Rows: protocol x metric; columns: methods (the layout of the paper's Table 1)."""
    first = next(iter(report["results"].values()))
    methods = list(first)
    lines = [f"Split `{report['split']}`, {report['windows']} windows, seed {report['seed']}; "
             "L2P in meters, GeoR in radians.", "",
             "| protocol | metric | " + " | ".join(methods) + " |",
             "| --- | --- | " + " | ".join("---" for _ in methods) + " |"]
    names = {"l2p": "Motion L2P", "geor": "Motion GeoR", "constraint_l2p": "Constraint L2P",
             "constraint_geor": "Constraint GeoR"}
    for proto, by_method in report["results"].items():
        for key, label in names.items():
            vals = [by_method[m][key] for m in methods]
            if all(math.isnan(v) for v in vals):
                continue
            lines.append(f"| {proto} | {label} | " + " | ".join(f"{v:.4f}" for v in vals) + " |")
    return "\n".join(lines) + "\n"


def write_report(report: dict, out: str | Path) -> None:
    out = Path(out)
    out.write_text(json.dumps(report, indent=1))
    out.with_suffix(".md").write_text(markdown_table(report))
