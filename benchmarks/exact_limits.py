"""How the exact post-pass (core/exact.py, ``meet_constraints``) scales: seconds and peak memory
on long windows and on many constraints.

Cases (``--cases``, default all but ``dense4000``):

- ``many``: 1,000 frames, 2,000 position constraints (random joints and frames, each target moved
  5-25 cm off the motion), keyframes at both ends;
- ``long``: 4,000 frames, 40 position and 10 rotation constraints spread over the window, planted
  feet from the motion's contacts, keyframes at both ends;
- ``dense4000``: 4,000 frames, 8,000 position constraints.

The motion is a sample take (walk_normal) repeated to the length. Each case runs once under
``tracemalloc`` (peak bytes NumPy and Python allocate during the call, above what was allocated
before it) and once untraced for the time (wall clock, and the process's CPU time, which a busy
machine inflates less); the kernel cache is emptied before each run, so both are a cold call. ``--impl FILE`` times another version of exact.py (e.g. one written out by
``git show HEAD:src/betweener/core/exact.py``) on the same inputs.

    python benchmarks/exact_limits.py [--cases many long dense4000] [--impl /tmp/exact_old.py]
"""

from __future__ import annotations

import argparse
import importlib.util
import time
import tracemalloc
from pathlib import Path

import numpy as np
import torch

from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import axis_angle_to_matrix, quaternion_to_matrix
from betweener.formats.motion import load_motion

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT.parent / "shared" / "data" / "samples" / "dataset-2_walk_normal_001.bvh"
D = torch.float64


def _module(impl: str | None):
    if impl is None:
        from betweener.core import exact
        return exact
    spec = importlib.util.spec_from_file_location("exact_under_test", impl)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _clear_caches(mod) -> None:
    """Empty the module's kernel caches (an lru_cache's cache_clear, or a cache object's clear)."""
    for name in dir(mod):
        if "kernel" in name.lower():
            obj = getattr(mod, name)
            clear = getattr(obj, "cache_clear", None) or getattr(obj, "clear", None)
            if callable(clear) and not isinstance(obj, type):
                clear()


def _case(motion, frames: int, n_pos: int, n_rot: int, planted: bool, seed: int = 0) -> dict:
    sk = motion.skeleton
    reps = -(-frames // motion.num_frames)
    q = torch.tensor(np.concatenate([motion.local_rotations] * reps)[:frames], dtype=D)
    root = torch.tensor(np.concatenate([motion.root_positions] * reps)[:frames], dtype=D)
    offsets = torch.tensor(sk.offsets, dtype=D)
    grot, gpos = forward_kinematics(quaternion_to_matrix(q), root, offsets, sk.parents)
    g = np.random.default_rng(seed)
    j = sk.num_joints
    pm = np.zeros((frames, j), bool)
    cells = g.choice((frames - 2) * j, n_pos, replace=False)
    pm[1 + cells // j, cells % j] = True
    pt = gpos.clone()
    d = g.normal(size=(n_pos, 3))
    d *= (0.05 + 0.2 * g.random((n_pos, 1))) / np.linalg.norm(d, axis=1, keepdims=True)
    pt[torch.from_numpy(pm)] += torch.from_numpy(d)
    rm = np.zeros((frames, j), bool)
    rt = grot.clone()
    if n_rot:
        cells = g.choice((frames - 2) * j, n_rot, replace=False)
        rm[1 + cells // j, cells % j] = True
        axis = g.normal(size=(n_rot, 3))
        axis *= 0.5 * g.random((n_rot, 1)) / np.linalg.norm(axis, axis=1, keepdims=True)
        rt[torch.from_numpy(rm)] = axis_angle_to_matrix(torch.from_numpy(axis)) @ rt[torch.from_numpy(rm)]
    plants = None
    if planted and motion.contacts is not None:
        c = np.concatenate([motion.contacts] * reps)[:frames] > 0.5
        plants = torch.zeros(frames, j, dtype=torch.bool)
        plants[:, list(sk.feet)] = torch.from_numpy(c)
    return {"local_rotations": q, "root_positions": root, "offsets": offsets, "parents": sk.parents,
            "position_targets": pt, "position_mask": torch.from_numpy(pm), "rotation_targets": rt,
            "rotation_mask": torch.from_numpy(rm), "keyframes": [0, frames - 1], "planted": plants}


CASES = {
    "many": (1000, 2000, 0, False),
    "long": (4000, 40, 10, True),
    "dense4000": (4000, 8000, 0, False),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", nargs="+", default=["many", "long"], choices=sorted(CASES))
    p.add_argument("--motion", default=str(SAMPLE), help="a BVH take on the model's skeleton")
    p.add_argument("--impl", default=None, help="another exact.py to time instead of betweener.core.exact")
    args = p.parse_args()
    mod = _module(args.impl)
    motion = load_motion(args.motion).with_contacts()
    torch.set_num_threads(1)
    for name in args.cases:
        frames, n_pos, n_rot, planted = CASES[name]
        kw = _case(motion, frames, n_pos, n_rot, planted)
        _clear_caches(mod)
        tracemalloc.start()
        base = tracemalloc.get_traced_memory()[0]
        q2, root2 = mod.meet_constraints(**kw)
        peak = tracemalloc.get_traced_memory()[1] - base
        tracemalloc.stop()
        _clear_caches(mod)
        start, cpu = time.perf_counter(), time.process_time()
        q2, root2 = mod.meet_constraints(**kw)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        pos, rot = mod.constraint_errors(q2, root2, kw["offsets"], kw["parents"], kw["position_targets"],
                                         kw["position_mask"], kw["rotation_targets"], kw["rotation_mask"])
        print(f"{name}: {frames} frames, {n_pos} position + {n_rot} rotation constraints"
              f"{', planted feet' if planted else ''}: {seconds:.2f} s ({cpu:.2f} s CPU), peak {peak / 2 ** 20:.1f} MiB; "
              f"errors: position max {float(pos.max()):.2e} m (median {float(pos.median()):.2e}), rotation max "
              f"{float(rot.max()) if len(rot) else 0.0:.2e} rad", flush=True)


if __name__ == "__main__":
    main()
