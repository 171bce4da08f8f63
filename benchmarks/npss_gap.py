"""Where SKEL-Betweener's NPSS lies against TwoStage's: each network's own output (no rig) on the eval's
in-distribution windows (5% constraints), NPSS per joint (the joint's global quaternion, 4 features;
pooled with the truth's power as weights, as the metric pools all joints), each joint's share of the
whole metric's weight, and the two models' ratio. NPSS is the spectra's earth mover's distance, so
a joint whose ratio stands out is one whose rotation over the window has the wrong frequency content;
beside it, each motion's share of that joint's power away from the window's mean (frequency 0):
below the truth's means too little change over the window, above it too much.

    python benchmarks/npss_gap.py [--windows 600] [--seed 11]
"""

import torch
from keyframes_only_gap import against_twostage
from tqdm import tqdm

from betweener.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from betweener.evaluation.evaluate import PROTOCOL_SEEDS, fixed_windows
from betweener.evaluation.metrics import continuous_quaternions, npss
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.models.skel_betweener import Inputs


def main() -> None:
    args, cache, models = against_twostage(__doc__)
    sk = cache.skeleton
    g = torch.Generator().manual_seed(args.seed * 100 + PROTOCOL_SEEDS.index("in-distribution"))  # the eval's draws
    sums = {m: torch.zeros(sk.num_joints, dtype=torch.float64) for m in models}
    weights = torch.zeros(sk.num_joints, dtype=torch.float64)
    moving = {m: torch.zeros(sk.num_joints, dtype=torch.float64) for m in [*models, "truth"]}
    for w in tqdm(fixed_windows(cache, args.windows, args.seed), desc="windows"):
        true_rot = quaternion_to_matrix(w.rotations)
        masks, tp, tr = sample_eval_constraints(w.positions, true_rot, protocol("in-distribution"), g)
        tq = torch.where(masks.rotation[..., None], matrix_to_quaternion(tr), w.rotations)
        inputs = Inputs(tp, tq, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks)
        truth = continuous_quaternions(matrix_to_quaternion(true_rot.double()))           # (B, T, J, 4)
        total, away = _power(truth)
        weights += total
        moving["truth"] += away
        for m, model in models.items():
            with torch.no_grad():
                out = model(inputs)
            pred = continuous_quaternions(matrix_to_quaternion(out.fk_rotations.double()))  # (B, T, J, 4)
            moving[m] += _power(pred)[1]
            for j in range(sk.num_joints):
                sums[m][j] += npss(pred[:, :, j], truth[:, :, j])[0]
    total = {m: float(sums[m].sum() / weights.sum()) for m in models}
    print(f"{args.split}, {args.windows} windows, 5% constraints, the networks' own output: "
          f"NPSS {total['skel-betweener']:.4f} / {total['twostage']:.4f} (SKEL-Betweener / TwoStage)")
    print("per joint: NPSS, SKEL-Betweener / TwoStage (ratio); the joint's share of the metric's weight; "
          "its share of the two models' gap; power away from frequency 0 (1e-4), SKEL-Betweener / TwoStage / truth")
    gap = float((sums["skel-betweener"] - sums["twostage"]).sum())
    for j, name in enumerate(sk.joints):
        a, b = (float(sums[m][j] / weights[j]) for m in models)
        share = float(weights[j] / weights.sum())
        part = float(sums["skel-betweener"][j] - sums["twostage"][j]) / gap if gap else float("nan")
        ac = " / ".join(f"{1e4 * float(moving[k][j] / weights[j]):6.1f}" for k in moving)
        print(f"  {name:12s} {a:.4f} / {b:.4f} ({a / b:.2f}x)  weight {100 * share:4.1f}%  gap {100 * part:5.1f}%  "
              f"moving {ac}")


def _power(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, T, J, 4) -> each (J,): the power at every frequency (for the truth, ``npss``'s weights), and
    away from frequency 0, summed over windows and components (the FFT's real part squared, as npss)."""
    power = torch.fft.fft(q, dim=1).real ** 2                                              # (B, T, J, 4)
    return power.sum(dim=(0, 1, 3)), power[:, 1:].sum(dim=(0, 1, 3))


if __name__ == "__main__":
    main()
