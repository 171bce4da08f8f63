"""The returned motion (without options.exact) under other settings of the post-pass that keeps
the network's reach: each setting overrides some of exact.reach_options' keywords and exact.NEAR,
and the motion is measured as product_motion.measure does (validation, OOD and 5%).

    python benchmarks/reach_pass_sweep.py --checkpoint runs/step_29000.pt \
        "radius=10,damping=1e-9" "damping=1e-3" "damping=1e-3,near=0.05" "trunk=1,root_turn=10,radius=10"

Keys: radius (frames), root_turn, trunk (the stiffness of the joints between the root and the
head), damping (m^2), near (m), spread; an empty setting is the rig's own. Session 18's sweeps in
docs/model.md ("Kept (session 18)") are this command's, 500 windows. With --latency it also times
the bench's 30-frame drag step without options.exact for each setting, twice: the second run
repeats the drag positions, so the network's passes come from the rig's cache and the post-pass is
most of it.
"""

import argparse
import functools

import numpy as np
import torch
from product_motion import measure

from betweener import bench
from betweener.core import exact
from betweener.data.cache import MotionCache
from betweener.rig import inference
from betweener.rig.inference import Inbetweener

KEYS = ("radius", "root_turn", "trunk", "damping", "near", "spread")


def parse_setting(text: str) -> dict:
    """'radius=16,damping=1e-3' -> {'radius': 16.0, 'damping': 0.001}; ValueError on an unknown key."""
    out = {}
    for part in filter(None, text.split(",")):
        key, _, value = part.partition("=")
        if key not in KEYS:
            raise ValueError(f"{key}: not one of {', '.join(KEYS)}")
        out[key] = float(value)
    return out


def apply(rig: Inbetweener, setting: dict, defaults: dict) -> None:
    """The rig's reach pass and NEAR as ``setting`` says, the rest as ``defaults`` (the rig's own)."""
    options = dict(defaults)
    for key in ("radius", "root_turn", "damping"):
        if key in setting:
            options[key] = setting[key]
    if "trunk" in setting and options["stiffness"] is not None:
        stiffness = np.asarray(defaults["stiffness"]).copy()
        stiffness[stiffness != 1.0] = setting["trunk"]
        options["stiffness"] = stiffness
    rig.reach_options = options
    spread = setting.get("spread", exact.SPREAD)
    original = exact.meet_constraints
    inference.meet_constraints = lambda *a, **k: original(*a, **{**k, "spread": spread})
    inference.kept_reach = functools.partial(exact.kept_reach, near=setting.get("near", exact.NEAR))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("settings", nargs="+", help="comma-separated key=value overrides (see above)")
    p.add_argument("--checkpoint", default=None, help="default: the bundled model")
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--windows", type=int, default=500)
    p.add_argument("--latency", action="store_true", help="also the 30-frame drag step without options.exact")
    args = p.parse_args()
    settings = [parse_setting(s) for s in args.settings]
    torch.set_num_threads(1)
    cache = MotionCache(args.data, "validation")
    rig = Inbetweener.load(args.checkpoint, backend="torch")
    defaults = dict(rig.reach_options)
    for text, setting in zip(args.settings, settings):
        apply(rig, setting, defaults)
        o = measure(rig, cache, args.windows, "ood")
        a = measure(rig, cache, args.windows, "in-distribution")
        line = (f"{text or 'the rig'}: OOD jerk {o['jerk']:.2f}x, skating {o['skating']:.2f}x, constraint L2P "
                f"{100 * o['constraint_l2p']:.2f} cm, motion L2P {o['l2p']:.4f} m | 5%: motion L2P {a['l2p']:.4f} m, "
                f"constraint L2P {100 * a['constraint_l2p']:.2f} cm, jerk {a['jerk']:.2f}x, skating {a['skating']:.2f}x")
        if args.latency:
            cold, warm = (bench.regenerate_latency(rig, 30, 40, exact=False)["median_ms"] for _ in range(2))
            line += f" | drag step {cold:.1f} ms, cached passes {warm:.1f} ms"
        print(line, flush=True)


if __name__ == "__main__":
    main()
