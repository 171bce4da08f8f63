"""Forward latency of the model on each CPU inference backend, batch 1.

    python benchmarks/inference_backends.py [--checkpoint models/skel-betweener-bn2.pt]
        [--frames 30 60 120] [--runs 30] [--threads 1 2] [--compile] [--json] [--compare B.pt ...]

Backends: eager torch, TorchScript (runtime.TracedBetweener) and ONNX
Runtime (runtime.OnnxBetweener), each on every --threads count; on 1
thread also ONNX Runtime with only the basic graph optimisations and with
denormals kept; with --compile, torch.compile (inductor, dynamic shapes;
minutes of compiling). Every backend runs the same random windows
(runtime.example_inputs); calls are timed one by one in interleaved
blocks, so that a change of load on a shared machine hits every backend
alike. Prints the median and 95th percentile (ms) per backend and window
length, and the largest FK position difference from eager torch, so that a
fast but wrong backend shows.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from betweener.models.registry import DEFAULT_CHECKPOINT, load_model
from betweener.models.skel_betweener import Inputs, Outputs
from betweener.rig.runtime import OnnxBetweener, TracedBetweener, example_inputs, export_onnx, session_options

BLOCK = 10  # calls per backend before moving on to the next


class Threads:
    """A backend run on a fixed number of torch intra-op threads (ONNX Runtime has its own)."""

    def __init__(self, fn, threads: int):
        self.fn, self.threads = fn, threads

    def __call__(self, inputs: Inputs) -> Outputs:
        torch.set_num_threads(self.threads)
        with torch.no_grad():
            return self.fn(inputs)


def backends(model, onnx_path: Path, threads: list[int], compile_: bool) -> dict:
    import onnxruntime as ort

    out = {}
    traced = TracedBetweener(model)
    for n in threads:
        s = "" if n == 1 else "s"
        out[f"torch eager, {n} thread{s}"] = Threads(model, n)
        out[f"TorchScript, {n} thread{s}"] = Threads(traced, n)
        out[f"ONNX Runtime, {n} thread{s}"] = OnnxBetweener(onnx_path, session_options(n))
    if 1 in threads:
        basic = session_options(1)
        basic.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
        out["ONNX Runtime, 1 thread, basic opt."] = OnnxBetweener(onnx_path, basic)
        denormals = session_options(1)
        ort.set_default_logger_severity(3)  # not the warning that the entry is overwritten
        denormals.add_session_config_entry("session.set_denormal_as_zero", "0")
        ort.set_default_logger_severity(2)
        out["ONNX Runtime, 1 thread, denormals"] = OnnxBetweener(onnx_path, denormals)
    if compile_:
        out[f"torch.compile, {threads[0]} thread(s)"] = Threads(torch.compile(model, dynamic=True), threads[0])
    return out


def measure(runners: dict, inputs: Inputs, runs: int) -> dict[str, list[float]]:
    """Milliseconds per call for every runner, after a warm-up call each."""
    ms = {name: [] for name in runners}
    for run in runners.values():
        run(inputs)
    while len(next(iter(ms.values()))) < runs:
        for name, run in runners.items():
            for _ in range(min(BLOCK, runs - len(ms[name]))):
                start = time.perf_counter()
                run(inputs)
                ms[name].append(1000 * (time.perf_counter() - start))
    return ms


def percentile(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100, method="inclusive")[int(q) - 1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    parser.add_argument("--frames", type=int, nargs="+", default=[30, 60, 120])
    parser.add_argument("--runs", type=int, default=30, help="timed calls per backend and length")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="intra-op thread counts to try")
    parser.add_argument("--compile", action="store_true", help="also torch.compile (slow to compile)")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    parser.add_argument("--compare", nargs="+", default=[], metavar="CHECKPOINT",
                        help="also these checkpoints (same skeleton) on TorchScript, 1 thread, in the same blocks")
    args = parser.parse_args()
    model, skeleton, _ = load_model(args.checkpoint)
    offsets = torch.as_tensor(skeleton.offsets)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        path = export_onnx(model, Path(tmp) / "model.onnx")
        export_s = time.perf_counter() - start
        runners = backends(model, path, args.threads, args.compile)
    eager = dict.fromkeys(runners, model)  # each runner's own model, which its FK difference is taken from
    for other in args.compare:
        m = load_model(other)[0]
        name = f"TorchScript, 1 thread, {Path(other).name}"
        runners[name], eager[name] = Threads(TracedBetweener(m), 1), m
    rows = []
    g = torch.Generator().manual_seed(0)
    for frames in args.frames:
        inputs = example_inputs(model, frames, offsets=offsets, generator=g)
        with torch.no_grad():
            want = {id(m): m(inputs).fk_positions for m in eager.values()}
        for name, ms in measure(runners, inputs, args.runs).items():
            error = (runners[name](inputs).fk_positions - want[id(eager[name])]).abs().max().item()
            rows.append({"backend": name, "frames": frames, "median_ms": statistics.median(ms),
                         "p95_ms": percentile(ms, 95), "max_fk_difference_m": error, "runs": len(ms)})
    if args.json:
        print(json.dumps({"checkpoint": args.checkpoint, "export_s": export_s, "rows": rows}, indent=1))
        return
    print(f"{args.checkpoint}: {model.num_parameters():,} parameters, {skeleton.num_joints} joints, batch 1, "
          f"{args.runs} calls each; ONNX export {export_s:.1f} s")
    print(f"{'backend':<36} " + " ".join(f"{f'{t} frames':>17}" for t in args.frames) + "  max FK diff (m)")
    print(f"{'':<36} " + " ".join(f"{'median / p95 ms':>17}" for _ in args.frames))
    for name in runners:
        mine = [r for r in rows if r["backend"] == name]
        cells = " ".join(f"{r['median_ms']:7.1f} / {r['p95_ms']:6.1f}" for r in mine)
        print(f"{name:<36} {cells}  {max(r['max_fk_difference_m'] for r in mine):.1e}")


if __name__ == "__main__":
    main()
