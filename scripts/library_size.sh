#!/bin/bash
# The library-size experiment: a finished default pipeline's fixed parts (policies, RD-Encoder, detector in
# DATA_DIR) retrieving from a library of N SingleArmGrasp episodes instead of the pipeline's 60, in a second data
# dir NEW_DIR (its library: a copy of DATA_DIR's plus library-partition seeds up to N, embedded by the same
# RD-Encoder). Nothing is trained. Resumable: every step skips what exists.
#   bash scripts/library_size.sh DATA_DIR NEW_DIR [N=600] [RESULTS_DIR=results/library_size]
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: $0 DATA_DIR NEW_DIR [N] [RESULTS_DIR]" >&2; exit 2; }
D9=$(realpath "$1"); D=$(realpath -m "$2"); N=${3:-600}; OUT=${4:-results/library_size}
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD MUJOCO_GL=${MUJOCO_GL:-egl}
for f in "$D9/library" "$D9/episodes/pipeline-default" "$D9/planner/detector.safetensors" "$D9/retriever/full"; do
  [ -e "$f" ] || { echo "error: $f missing: run \`icivla pipeline run --config default --data-dir $D9\` first" >&2; exit 2; }
done
mkdir -p "$D/episodes" "$OUT"
[ -e "$D/episodes/pipeline-default" ] || ln -s "$D9/episodes/pipeline-default" "$D/episodes/pipeline-default"
[ -d "$D/library" ] || cp -a "$D9/library" "$D/library"  # its episodes point into episodes/pipeline-default
[ -f "$D/episodes/lib$N/library/meta/info.json" ] || python3 -m app.cli data generate --config full --tasks SingleArmGrasp --workers 2 --name "lib$N" \
  --episodes policy_train=0 retriever_train=0 validation=0 evaluation=0 library="$N" --out "$D/episodes/lib$N"
RET=$(ls -d "$D9"/retriever/full/cycle_* | sort -V | tail -1)
# adds only the episodes not yet in (the statistics stay the library's), embedded on insert by the same RD-Encoder
python3 -m app.cli library build --episodes "$D/episodes/lib$N" --data-dir "$D" --retriever "$RET"
python3 -m app.cli retriever index --checkpoint "$RET" --data-dir "$D" --only-missing
TR="--tracker visual --tracker-checkpoint $D9/planner/detector.safetensors"
for v in full nn-replay naive-icl; do
  [ -f "$OUT/$v.json" ] && continue
  ck=""; [ $v != nn-replay ] && ck="--checkpoint $D9/runs/policy-$v/checkpoint"
  python3 -m app.cli policy eval --variant $v --task SingleArmGrasp --episodes 50 --workers 2 --data-dir "$D" $ck \
    --no-record $TR --out "$OUT/$v.json"
done
echo "done: $OUT"
