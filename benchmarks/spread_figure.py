"""The figure of docs/model.md's "Big corrections spread wider": a new 30-frame shot of the bundled
model, its left hand dragged 25 cm along x at frame 12; the hand's x and speed over the shot
before the drag, returned without options.exact at spread 1 (before session 15) and at
exact.SPREAD (now), and with options.exact (spread apart since session 16).

    python benchmarks/spread_figure.py --out docs/figures/spread-session15.png
"""

import argparse

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from betweener.core.exact import SPREAD
from betweener.rig import inference
from betweener.rig.inference import Inbetweener
from betweener.rig.session import Rig


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="docs/figures/spread-session15.png")
    args = p.parse_args()
    model = Inbetweener.load(backend="torch")
    hand = model.skeleton.index("Hand_L")

    def dragged(exact: bool, spread: float) -> tuple[np.ndarray, np.ndarray]:
        inference.SPREAD = spread  # what Inbetweener.run's post-pass spreads by
        rig = Rig.new(model, frames=30)
        rig.exact = exact
        before = rig.regenerate().global_transforms()[1][:, hand]                # (T, 3)
        rig.set_constraint(12, "Hand_L", "position", (before[12] + [0.25, 0.0, 0.0]).tolist())
        return before, rig.regenerate().global_transforms()[1][:, hand]

    before, narrow = dragged(False, 1.0)
    _, wide = dragged(False, SPREAD)
    _, exact = dragged(True, SPREAD)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for path, label in ((before, "before the drag"), (narrow, "returned, spread 1 (session 14)"),
                        (wide, f"returned, spread {SPREAD:g} (now)"), (exact, f"options.exact (spread {SPREAD:g}, apart)")):
        ax[0].plot(path[:, 0], marker=".", label=label)
        ax[1].plot(100 * np.linalg.norm(np.diff(path, axis=0), axis=-1), marker=".", label=label)
    for a, title in zip(ax, ("Hand_L x (m), dragged 25 cm at frame 12", "Hand_L speed (cm/frame)")):
        a.axvline(12, color="gray", lw=0.5)
        a.set_title(title)
        a.set_xlabel("frame")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(args.out)


if __name__ == "__main__":
    main()
