"""Issue 19's bar on more windows: a character's motion L2P (mapped bones, over the hip-height ratio)
against the model's on the same requests (hands and feet constrained on frames 8, 15 and 22 of a
30-frame window, options.exact), on the sample takes retargeted onto the test characters.

    python benchmarks/character_gap.py                      # the test's six windows, and 55 of all 12 takes
    python benchmarks/character_gap.py --trunk-stiffness 1  # a character's trunk as supple as its limbs
    python benchmarks/character_gap.py --spread 2           # every exact post-pass at spread 2

docs/characters.md's trunk-stiffness figures and docs/model.md's exact-spread one are this command's.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import test_character as tc  # the test's characters and requests
from conftest import sample_files

from betweener.core import exact
from betweener.formats.character import read_character
from betweener.formats.motion import load_motion
from betweener.rig import character as chm
from betweener.rig import inference
from betweener.rig.character import CharacterInbetweener, motion_to_character
from betweener.rig.inference import Inbetweener

SIX = ("walk_normal", "run_active", "wave-both")  # the takes of tests/test_character.py


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--characters", nargs="+", default=["gltf", "bvhtools"], choices=sorted(tc.CHARACTERS))
    p.add_argument("--trunk-stiffness", type=float, default=chm.TRUNK_STIFFNESS)
    p.add_argument("--spread", type=float, default=None, help="default: the rig's (exact.SPREAD, apart)")
    args = p.parse_args()
    chm.TRUNK_STIFFNESS = args.trunk_stiffness
    if args.spread is not None:  # an experiment: the model's and the characters' post-passes at this spread
        def spread(*a, **kw):
            return exact.meet_constraints(*a, **{**kw, "spread": args.spread})
        inference.meet_constraints = chm.meet_constraints = spread
    model = Inbetweener.load(None)
    for which in args.characters:
        path, kw = tc.CHARACTERS[which]
        rig = CharacterInbetweener(model, read_character(path, **kw))
        sk, rt = rig.skeleton, rig.retarget
        mapped = [sk.index(rig.mapping[m]) for m in model.skeleton.joints]
        six, every = ([], []), ([], [])
        for take_path in sample_files():
            take = load_motion(take_path).with_contacts()
            on_it = motion_to_character(take, rig.character, rt)
            ends = (5, take.num_frames - 35)
            for start in sorted(set(range(5, take.num_frames - 34, 40)) | {ends[1]}):
                model_request, request = tc._window_requests(take, on_it, rig.mapping, start)
                ours = np.array(rig(request)["positions"])[1:-1, mapped]
                theirs = np.array(model(model_request)["positions"])[1:-1]
                o = np.linalg.norm(ours - on_it.global_transforms()[1][start + 1:start + 29][:, mapped], axis=-1)
                t = np.linalg.norm(theirs - take.global_transforms()[1][start + 1:start + 29], axis=-1)
                for into, keep in ((every, True), (six, start in ends and any(w in take_path.name for w in SIX))):
                    if keep:
                        into[0].append(o.mean() / rt.scale)
                        into[1].append(t.mean())
        for name, (ours, theirs) in (("the test's six windows", six), (f"{len(every[0])} windows", every)):
            print(f"{which}, {name}: character {np.mean(ours):.5f} m, model {np.mean(theirs):.5f} m, "
                  f"{100 * (np.mean(ours) / np.mean(theirs) - 1):+.1f}%")


if __name__ == "__main__":
    main()
