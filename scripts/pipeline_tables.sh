#!/bin/bash
# Issue 9's other tables with the parts a finished `icivla pipeline run --config default` left in DATA_DIR:
# the timeline figure, N_e sensitivity, mining cycles (a 7-cycle RD-Encoder), the retriever ablations, the
# ablation table (two more policies fine-tuned like full) and test-time adaptation (LiftCubeHigh). ~90 min on
# 2 cores (its first run: 100 min, a 22 min pause included, before adaptation's ~7 min). Resumable: a finished step is skipped
# (its output exists), trainings resume from their checkpoints.
#   bash scripts/pipeline_tables.sh DATA_DIR [RESULTS_DIR]      (default results/pipeline_default)
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: $0 DATA_DIR [RESULTS_DIR]" >&2; exit 2; }
D=$(realpath "$1"); OUT=${2:-results/pipeline_default}
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD MUJOCO_GL=${MUJOCO_GL:-egl}
EP=$D/episodes/pipeline-default
for f in "$EP" "$D/runs/policy-full/checkpoint" "$D/runs/policy-no-context/checkpoint" "$D/planner/detector.safetensors"; do
  [ -e "$f" ] || { echo "error: $f missing: run \`icivla pipeline run --config default --data-dir $D\` first" >&2; exit 2; }
done
TR="--tracker visual --tracker-checkpoint $D/planner/detector.safetensors"
EV="--task SingleArmGrasp --episodes 50 --workers 2 --data-dir $D --checkpoint-root $D/runs --out-dir $OUT --no-record $TR"
icv() { echo "=== $(date -u +%H:%M:%S) icivla $*"; python3 -m app.cli "$@"; }
done_cycles() { python3 -c "import json,sys; s=json.load(open('$1/state.json')); sys.exit(0 if $2 else 1)" 2>/dev/null; }
[ -f "$OUT/timeline_SingleArmGrasp.png" ] || icv eval timeline --variant full --task SingleArmGrasp \
  --checkpoint "$D/runs/policy-full/checkpoint" --data-dir "$D" --out-dir "$OUT" $TR
[ -f "$OUT/context_size.json" ] || icv eval context-size $EV
RT="retriever train --episodes $EP --data-dir $D --config default --epochs 3 --seed 0 --threads 2"
done_cycles "$D/retriever/cycles7" "s['completed'] >= 7" || icv $RT --run-dir "$D/retriever/cycles7" --max-cycles 7 --epsilon 0
[ -f "$OUT/mining_cycles.json" ] || icv eval cycles $EV --retriever-run "$D/retriever/cycles7"
done_cycles "$D/retriever/no_dtw" "s.get('stopped')" || icv $RT --run-dir "$D/retriever/no_dtw" --max-cycles 5 --no-dtw
done_cycles "$D/retriever/no_semantic_filter" "s.get('stopped')" || \
  icv $RT --run-dir "$D/retriever/no_semantic_filter" --max-cycles 5 --no-semantic-filter
PT="policy train --config default --episodes $EP --data-dir $D --threads 2 --seed 0 --set number_embedding=value
    --set action_frame=ee --set goal_tokens=true --set goal_frame=gripper --tower-lr-scale 0.0
    --init-from $D/runs/policy-no-context/checkpoint --steps 900 --lr 0.0003"
trained() { python3 -c "import json,sys; sys.exit(0 if json.load(open('$1/log.json'))['steps'] >= 900 else 1)" 2>/dev/null; }
trained "$D/runs/policy-no-dtw" || icv $PT --variant no-dtw --out "$D/runs/policy-no-dtw" --retriever "$D/retriever/no_dtw"
trained "$D/runs/policy-no-semantic" || \
  icv $PT --variant no-semantic --out "$D/runs/policy-no-semantic" --retriever "$D/retriever/no_semantic_filter"
[ -f "$OUT/ablations.json" ] || icv eval ablations $EV
# test-time adaptation on the one variant of this SingleArmGrasp policy's family (the first demo through teleop)
[ -f "$OUT/adapt.json" ] || icv eval adapt --variants LiftCubeHigh --variant full --episodes 50 --workers 2 \
  --data-dir "$D" --checkpoint-root "$D/runs" --out-dir "$OUT" --no-record $TR
echo "=== done $(date -u +%H:%M:%S): $OUT"
