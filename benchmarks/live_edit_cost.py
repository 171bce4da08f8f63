"""CPU time of the server's work for one live edit of a drag, piece by piece.

The shot is ``betweener bench``'s 30-frame one (``bench._shot``); the drag moves a position
constraint on Hand_L at frame 14 through ``bench._drag_position``, every step a new position (no
cached window). It reports the median CPU milliseconds (``time.process_time``, which a busy
machine inflates less than the wall clock) of:

- ``regenerate``: one drag step (set the constraint, regenerate the shot);
- ``regenerate_whole_rotation``: the same with a whole rotation constraint on Hand_R at frame 20;
- ``regenerate_channel``: the same with that rotation pinning one Euler channel (the graph
  editor's drag), which the network is not given and the exact post-pass meets;
- ``curves_4``: the four curves a live reply carries (``Rig.curve`` for both hands and feet);
- ``global_transforms``: ``Motion.global_transforms`` of the shot's motion.

One intra-op thread, as the server runs. Pause other work (training) first.

    python benchmarks/live_edit_cost.py [--steps 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import torch

from betweener.bench import _drag_position, _shot
from betweener.rig.inference import Inbetweener

CURVE_JOINTS = ("Hand_L", "Hand_R", "Foot_L", "Foot_R")
ROTATION = [0.9, 0.1, 0.3, 0.3]  # Hand_R's target at frame 20, far from the motion


def cpu_ms(fn, steps: int) -> float:
    """Median CPU ms of fn(i) over ``steps`` calls, after three warm-up calls."""
    for i in range(3):
        fn(10_000 + i)
    times = []
    for i in range(steps):
        t = time.process_time()
        fn(i)
        times.append((time.process_time() - t) * 1000)
    return statistics.median(times)


def drag_cost(model: Inbetweener, steps: int, rotation: dict | None) -> float:
    rig = _shot(model, 30)
    if rotation is not None:
        rig.set_constraint(20, "Hand_R", "rotation", ROTATION, **rotation)
    rig.regenerate()

    def step(i: int) -> None:
        rig.set_constraint(14, "Hand_L", "position", _drag_position(i, 14), drag="bench")
        rig.regenerate()
    return cpu_ms(step, steps)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(1)
    model = Inbetweener.load()
    out = {"cpu": platform.processor() or platform.machine()}
    try:
        out["cpu"] = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    out["regenerate"] = drag_cost(model, args.steps, None)
    out["regenerate_whole_rotation"] = drag_cost(model, args.steps, {})
    out["regenerate_channel"] = drag_cost(model, args.steps, {"channels": [1]})
    rig = _shot(model, 30)
    motion = rig.regenerate()
    transforms = motion.global_transforms()
    out["curves_4"] = cpu_ms(lambda i: rig.curves(CURVE_JOINTS, motion, transforms=transforms), args.steps)
    out["global_transforms"] = cpu_ms(lambda i: motion.global_transforms(), args.steps)
    if args.json:
        print(json.dumps(out))
        return
    print(f"{out.pop('cpu')}, 1 thread, median CPU ms of {args.steps}:")
    for name, ms in out.items():
        print(f"  {name:<28} {ms:7.1f}")


if __name__ == "__main__":
    main()
