"""The figures of `options.exact`'s spread (docs/model.md, "Big corrections spread wider"; docs/rig.md,
"Latency"): the rig's exact post-pass narrow (spread 1), spread apart (the rig now: within each
correction's gap to the next constrained frame) and spread without the gap, on

- tests/test_motion_quality.py's three 25 cm hand drags in a new 30-frame shot: the hand's mean
  jerk after the drag, as x before it;
- OOD validation windows through `Inbetweener.run` with options.exact: the share of position
  constraints met within 1 mm, their mean error, mean jerk and foot skating as x the windows' own;
- with --latency, the 30-frame drag step of `betweener bench` (medians of interleaved runs).

    python benchmarks/exact_spread.py [--checkpoint FILE] [--windows 100] [--latency]
"""

import argparse
import statistics

import numpy as np
import torch

from betweener import bench
from betweener.core.exact import SPREAD
from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import fixed_windows, window_request
from betweener.evaluation.metrics import foot_skating, mean_jerk
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.rig import inference
from betweener.rig.inference import Inbetweener
from betweener.rig.session import Rig

PASSES = {"narrow (spread 1)": {"spread": 1.0, "apart": False}, "apart (the rig)": {},
          f"spread {SPREAD:g} without the gap": {"apart": False}}


def _jerk(p: np.ndarray) -> float:
    return float(np.linalg.norm(p[3:] - 3 * p[2:-1] + 3 * p[1:-2] - p[:-3], axis=-1).mean())


def drags(model: Inbetweener) -> list[float]:
    """The hand's jerk after each of the three 25 cm drags, as x before it."""
    hand = model.skeleton.index("Hand_L")
    out = []
    for offset in ((0, 0.25, 0), (0.25, 0, 0), (0, 0, 0.25)):
        rig = Rig.new(model, frames=30)
        before = rig.regenerate().global_transforms()[1][:, hand]
        rig.set_constraint(12, "Hand_L", "position", (before[12] + np.asarray(offset)).tolist())
        out.append(_jerk(rig.regenerate().global_transforms()[1][:, hand]) / _jerk(before))
    return out


def ood_exact(model: Inbetweener, cache: MotionCache, windows: int) -> dict:
    """options.exact on OOD validation windows: constraints met, jerk and skating as x the truth's."""
    sk = cache.skeleton
    g = torch.Generator().manual_seed(11)
    errors, sums = [], dict.fromkeys(("jerk", "truth_jerk", "skate", "truth_skate"), 0.0)
    for w in fixed_windows(cache, windows, 1, batch=50):
        masks, target_pos, target_rot = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations),
                                                                protocol("ood"), g)
        sums["truth_jerk"] += mean_jerk(w.positions)[0]
        sums["truth_skate"] += foot_skating(w.positions, w.contacts, list(sk.feet))[0]
        for b in range(w.shape[0]):
            m = model.run(window_request(w, b, masks, target_pos, target_rot, True))
            _, pos = forward_kinematics(quaternion_to_matrix(torch.from_numpy(m.local_rotations))[None],
                                        torch.from_numpy(m.root_positions)[None], w.offsets[b:b + 1, None].double(),
                                        sk.parents)                                        # (1, T, J, 3)
            given = masks.position[b] & ~masks.keyframes[b][:, None]
            errors += (pos[0] - target_pos[b].double()).norm(dim=-1)[given].tolist()
            sums["jerk"] += mean_jerk(pos)[0]
            sums["skate"] += foot_skating(pos, w.contacts[b:b + 1], list(sk.feet))[0]
    e = 100 * np.array(errors)
    return {"met": float(np.mean(e < 0.1)), "error_cm": float(e.mean()), "jerk": sums["jerk"] / sums["truth_jerk"],
            "skating": sums["skate"] / sums["truth_skate"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="default: the bundled model")
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--windows", type=int, default=100)
    p.add_argument("--latency", action="store_true", help="also the 30-frame drag step, 4 interleaved runs each")
    args = p.parse_args()
    torch.set_num_threads(1)
    model = Inbetweener.load(args.checkpoint, backend="torch")
    cache = MotionCache(args.data, "validation")
    original = inference.meet_constraints
    for name, kw in PASSES.items():
        inference.meet_constraints = lambda *a, kw=kw, **k: original(*a, **{**k, **kw})
        o = ood_exact(model, cache, args.windows)
        print(f"{name}: 25 cm drags {' / '.join(f'{x:.2f}x' for x in drags(model))}; OOD, {args.windows} windows: "
              f"{o['met']:.1%} met within 1 mm, mean error {o['error_cm']:.2f} cm, jerk {o['jerk']:.2f}x, "
              f"skating {o['skating']:.2f}x")
    if args.latency:
        fast = Inbetweener.load(args.checkpoint)
        times = {name: [] for name in list(PASSES)[:2]}
        for _ in range(4):
            for name, ms in times.items():
                inference.meet_constraints = lambda *a, kw=PASSES[name], **k: original(*a, **{**k, **kw})
                ms.append(bench.regenerate_latency(fast, 30, 40)["median_ms"])
        for name, ms in times.items():
            print(f"{name}: 30-frame drag step {statistics.median(ms):.1f} ms (runs {', '.join(f'{x:.1f}' for x in ms)}; "
                  f"{bench.hardware(1)})")
    inference.meet_constraints = original


if __name__ == "__main__":
    main()
