#!/usr/bin/env bash
# The main job until the editor lands: the command's help, then a sample take
# converted BVH -> NPZ -> BVH and to betweener.motion/1 JSON under demo/, then
# (with the bundled model) a request built from it answered by betweener inbetween, and a
# rig session; without the sample take only the rig session runs, from rest poses.
set -euo pipefail
cd "$(dirname "$0")/.."
sample=${SAMPLE:-../shared/data/samples/dataset-2_walk_normal_001.bvh}
.venv/bin/betweener --help
mkdir -p demo
if [ ! -f "$sample" ]; then
  echo "no sample take at $sample (set SAMPLE=path/to/take.bvh): only the rig session runs, from rest poses" >&2
fi
if [ -f "$sample" ]; then
.venv/bin/betweener convert "$sample" demo/take.npz
.venv/bin/betweener convert demo/take.npz demo/take.bvh
.venv/bin/betweener convert "$sample" demo/take.json
echo "demo/: take.npz (arrays), take.bvh (written back), take.json (betweener.motion/1)"
fi
if [ -f "$sample" ] && [ -f models/skel-betweener-bn2.pt ]; then
  # a request from the sample: frames 40 and 69 as keyframes, a hand and a foot pinned in between
  .venv/bin/python - "$sample" demo/request.json <<'PY'
import json, sys
from betweener.inference import request_from_motion
from betweener.motion import load_motion
motion = load_motion(sys.argv[1]).with_contacts()
request = request_from_motion(motion, 40, 30, positions=[(12, "Hand_L"), (20, "Foot_R")], rotations=[(15, "Head")])
open(sys.argv[2], "w").write(json.dumps(request, indent=1))
PY
  .venv/bin/betweener inbetween demo/request.json -o demo/inbetween.json --bvh demo/inbetween.bvh
  echo "demo/: request.json (betweener.request/1) -> inbetween.json (betweener.motion/1) and inbetween.bvh"
fi
if [ -f models/skel-betweener-bn2.pt ]; then
  # an authoring session: a 60-frame shot, three keyframes taken from the sample, a hand dragged, one undo
  .venv/bin/python - "$sample" <<'PY'
import sys
from pathlib import Path
from betweener.inference import Inbetweener
from betweener.rig import Rig
rig = Rig.new(Inbetweener.load(), frames=60, distance=2.0)
if Path(sys.argv[1]).is_file():
    rig.import_take(Path(sys.argv[1]).read_text(), "walk")
    rig.keyframe_from_take("walk", 40, 0)
    rig.keyframe_from_take("walk", 70, 30)
    rig.keyframe_from_take("walk", 99, 59)
hand = rig.regenerate().global_transforms()[1][15, rig.skeleton.index("Hand_L")]
for i in range(5):  # raise the left hand by up to 10 cm at frame 15, as a drag
    rig.set_constraint(15, "Hand_L", "position", (hand + [0.0, 0.025 * i, 0.0]).tolist(), drag="demo")
rig.set_constraint(45, "Head", "rotation", [1.0, 0.0, 0.0, 0.0])
rig.undo()
rig.save("demo/project.json")
rig.export_bvh("demo/shot.bvh")
print("demo/: project.json (betweener.project/1) and shot.bvh, a 60-frame shot from a rig session")
PY
  echo "next: 'betweener serve' runs the rig's local server (docs/rig.md)"
fi
