#!/usr/bin/env bash
# The main job until the editor lands: the command's help, then a sample take
# converted BVH -> NPZ -> BVH and to betweener.motion/1 JSON under demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
sample=${SAMPLE:-../shared/data/samples/dataset-2_walk_normal_001.bvh}
.venv/bin/betweener --help
if [ ! -f "$sample" ]; then
  echo "no sample take at $sample (set SAMPLE=path/to/take.bvh)" >&2
  exit 1
fi
mkdir -p demo
.venv/bin/betweener convert "$sample" demo/take.npz
.venv/bin/betweener convert demo/take.npz demo/take.bvh
.venv/bin/betweener convert "$sample" demo/take.json
echo "demo/: take.npz (arrays), take.bvh (written back), take.json (betweener.motion/1)"
