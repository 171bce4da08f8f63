"""One CPU forward pass of the model for a 30-frame window (batch 1).

    python benchmarks/latency.py [--checkpoint models/skel-betweener-bn2.pt] [--threads 1] [--backend torch]

Reports the median over --runs passes (after warm-up) of the model alone
and of a whole request (validation, canonicalisation, model, back to the
world frame) through the Inbetweener, on one backend (default: eager
torch; benchmarks/inference_backends.py compares them all).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from betweener.formats.motion import load_motion
from betweener.models.registry import DEFAULT_CHECKPOINT
from betweener.rig.inference import BACKENDS, Inbetweener, request_from_motion


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument("--sample", default="../shared/data/samples/dataset-2_walk_normal_001.bvh")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--backend", choices=BACKENDS, default="torch")
    parser.add_argument("--runs", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rig = Inbetweener.load(args.checkpoint, args.backend, args.threads)
    motion = load_motion(args.sample).with_contacts()
    request = request_from_motion(motion, 0, 30, positions=[(10, "Hand_L"), (20, "Foot_R")], rotations=[(15, "Head")])
    from betweener.rig.request import parse_request

    parsed = parse_request(request, rig.skeleton)
    captured = {}
    original = rig.forward

    def capture(inputs):
        captured["inputs"] = inputs
        return original(inputs)

    rig.forward = capture
    rig(request)
    rig.forward = original
    inputs = captured["inputs"]
    with torch.no_grad():
        for _ in range(5):
            rig.forward(inputs)
        model_ms = []
        for _ in range(args.runs):
            t = time.perf_counter()
            rig.forward(inputs)
            model_ms.append(1000 * (time.perf_counter() - t))
    request_ms = []
    for _ in range(args.runs):
        t = time.perf_counter()
        rig(request)
        request_ms.append(1000 * (time.perf_counter() - t))
    print(f"{args.checkpoint}: {rig.model.num_parameters():,} parameters, {args.backend}, {args.threads} thread(s), "
          f"{parsed.frames} frames x {rig.skeleton.num_joints} joints")
    print(f"model forward: median {statistics.median(model_ms):.1f} ms (min {min(model_ms):.1f})")
    print(f"whole request: median {statistics.median(request_ms):.1f} ms (min {min(request_ms):.1f})")


if __name__ == "__main__":
    main()
