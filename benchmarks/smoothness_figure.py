"""Issue 16's figure of one release: jerk and foot sliding frame by frame over one test window (5%
constraints), the bundled model's returned motion against TwoStage and the mocap
(evaluation.figures.plot_smoothness, which `make results` draws as docs/figures/smoothness.png).

    python benchmarks/smoothness_figure.py --out docs/figures/smoothness-session17.png
"""

import argparse

from betweener.data.cache import MotionCache
from betweener.evaluation.figures import plot_smoothness
from betweener.models.registry import DEFAULT_CHECKPOINT, lineage, load_model
from betweener.rig.inference import Inbetweener


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    p.add_argument("--twostage", default="models/twostage-bn2.pt")
    p.add_argument("--data", default="data/bn2")
    p.add_argument("--out", required=True)
    p.add_argument("--label", help="the model's name on the figure (default: its step, counted over "
                   "the runs it started from)")
    args = p.parse_args()
    model, skeleton, ckpt = load_model(args.checkpoint)
    twostage, _, _ = load_model(args.twostage)
    name = args.label or f"skel-betweener (step {lineage(ckpt)['steps']:,})"
    plot_smoothness({name: Inbetweener(model.eval(), skeleton)}, {"twostage": twostage.eval()},
                    MotionCache(args.data, "test"), args.out, seed=0)


if __name__ == "__main__":
    main()
