"""The motion `betweener inbetween` returns, window by window through `Inbetweener.run`, on
validation windows of one length range: motion L2P, constraint L2P, mean jerk and foot skating
(as x the windows' own motion), and how much of the skating lies within 4 frames of a constraint
on a leg (which the OOD protocol moves by up to 28 cm, often during a planted span).

    python benchmarks/product_motion.py --checkpoint models/skel-betweener-v2-bn2.pt \
        --frames 61 120 --windows 30 --protocol in-distribution [--exact]

Session 14's one-off figures in docs/model.md and docs/results.md (the plan and the second level
of long shots, the returned motion keeping the network's reach, the OOD skating near leg
constraints) are this command's: long buckets with --windows 30 (windows seeded by the bucket's
last frame, as before), 10-30 frames with --windows 100 (seed 1). Run it on a checkout of the
code before a change for the "before" column. Session 15's spread figures: --spread 1 for the
returned motion before it, --exact --spread 2 for the exact pass with it.
"""

import argparse

import numpy as np
import torch

from betweener.core.exact import meet_constraints
from betweener.core.kinematics import forward_kinematics
from betweener.core.rotations import quaternion_to_matrix
from betweener.data.cache import MotionCache
from betweener.evaluation.evaluate import fixed_windows, window_request
from betweener.evaluation.metrics import foot_skating, mean_jerk
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.rig import inference
from betweener.rig.inference import Inbetweener
from betweener.rig.longshot import plan_joints

NEAR = 4  # frames around a leg constraint counted as its neighbourhood


def measure(rig: Inbetweener, cache: MotionCache, windows: int, protocol_name: str, exact: bool = False,
            frames: tuple[int, int] = (10, 30)) -> dict:
    """The returned (or, with ``exact``, exact) motion's figures on fixed windows of ``cache``:
    motion and constraint L2P (m), mean jerk and foot skating as x the windows' own, and the
    skating within NEAR frames of a leg constraint (x, and its share of all)."""
    sk = cache.skeleton
    lo, hi = frames
    long = hi > 30
    batch = 10 if long else 50
    batches = fixed_windows(cache, windows, 7 + hi if long else 1, batch=batch, min_frames=lo, max_frames=hi)
    g = torch.Generator().manual_seed(700 + hi if long else 11)
    feet, legs = list(sk.feet), [j for j in plan_joints(sk.parents, sk.feet) if j != 0]
    sums = dict.fromkeys(("jerk", "jerk_n", "skate", "skate_n", "near", "near_n", "l2p", "l2p_n", "con", "con_n"), 0.0)
    truth = dict.fromkeys(("jerk", "jerk_n", "skate", "skate_n"), 0.0)
    for w in batches:
        masks, target_pos, target_rot = sample_eval_constraints(w.positions, quaternion_to_matrix(w.rotations),
                                                                protocol(protocol_name), g)
        for key, (total, count) in (("jerk", mean_jerk(w.positions)),
                                    ("skate", foot_skating(w.positions, w.contacts, feet))):
            truth[key] += total
            truth[f"{key}_n"] += count
        for b in range(w.shape[0]):
            m = rig.run(window_request(w, b, masks, target_pos, target_rot, exact))
            _, pos = forward_kinematics(quaternion_to_matrix(torch.from_numpy(m.local_rotations))[None],
                                        torch.from_numpy(m.root_positions)[None], w.offsets[b:b + 1, None].double(),
                                        sk.parents)                                        # (1, T, J, 3)
            for key, (total, count) in (("jerk", mean_jerk(pos)), ("skate", foot_skating(pos, w.contacts[b:b + 1], feet))):
                sums[key] += total
                sums[f"{key}_n"] += count
            unknown = ~masks.position[b]
            sums["l2p"] += float((pos[0] - w.positions[b].double()).norm(dim=-1)[unknown].sum())
            sums["l2p_n"] += int(unknown.sum())
            given = masks.position[b] & ~masks.keyframes[b][:, None]
            sums["con"] += float((pos[0] - target_pos[b].double()).norm(dim=-1)[given].sum())
            sums["con_n"] += int(given.sum())
            # the skating of the frame steps near a constraint on a leg
            speed = 100 * (pos[0, 1:, feet] - pos[0, :-1, feet])[..., [0, 2]].norm(dim=-1)   # (T-1, F) cm/frame
            planted = (w.contacts[b, 1:, feet] > 0.5) & (w.contacts[b, :-1, feet] > 0.5)
            on_legs = ((masks.position[b] | masks.rotation[b])[:, legs].any(-1) & ~masks.keyframes[b]).numpy()
            near = np.zeros(pos.shape[1] - 1, dtype=bool)
            for f in np.flatnonzero(on_legs):
                near[max(0, f - NEAR):f + NEAR] = True
            chosen = torch.from_numpy(near)[:, None] & planted
            sums["near"] += float(speed[chosen].sum())
            sums["near_n"] += int(chosen.sum())
    jerk_ref, skate_ref = truth["jerk"] / truth["jerk_n"], truth["skate"] / truth["skate_n"]
    skate = sums["skate"] / max(1, sums["skate_n"])
    return {"windows": len(batches) * batch, "l2p": sums["l2p"] / sums["l2p_n"],
            "constraint_l2p": sums["con"] / max(1, sums["con_n"]), "jerk": sums["jerk"] / sums["jerk_n"] / jerk_ref,
            "skating": skate / skate_ref, "near": sums["near"] / max(1, sums["near_n"]) / skate_ref,
            "near_share": sums["near"] / max(1e-12, sums["skate"])}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="default: the bundled model (and its long-shot model)")
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--split", default="validation")
    p.add_argument("--frames", type=int, nargs=2, default=(10, 30), metavar=("MIN", "MAX"))
    p.add_argument("--windows", type=int, default=100)
    p.add_argument("--protocol", default="in-distribution")
    p.add_argument("--exact", action="store_true", help="with options.exact (the rig's default)")
    p.add_argument("--spread", type=float, default=None,
                   help="the post-pass's spread (exact.meet_constraints) on either path; default: the rig's "
                        "(exact.SPREAD; with options.exact only within each correction's gap, apart)")
    args = p.parse_args()
    if args.spread is not None:  # an experiment: every post-pass of the rig at this spread
        inference.meet_constraints = lambda *a, **kw: meet_constraints(*a, **{**kw, "spread": args.spread})
    torch.set_num_threads(1)
    cache = MotionCache(args.data, args.split)
    rig = Inbetweener.load(args.checkpoint, backend="torch")
    lo, hi = args.frames
    f = measure(rig, cache, args.windows, args.protocol, args.exact, (lo, hi))
    print(f"{args.checkpoint or 'bundled'}, {lo}-{hi} frames, {args.protocol}, {f['windows']} windows, "
          f"{'exact' if args.exact else 'returned'}: motion L2P {f['l2p']:.4f} m, "
          f"constraint L2P {100 * f['constraint_l2p']:.2f} cm, "
          f"mean jerk {f['jerk']:.2f}x, foot skating {f['skating']:.2f}x; "
          f"within {NEAR} frames of a leg constraint: {f['near']:.2f}x, {f['near_share']:.0%} of the sliding")


if __name__ == "__main__":
    main()
