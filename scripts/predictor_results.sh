#!/usr/bin/env bash
# Regenerate the predictor results of results/predictor/README.md: grasp_cup (100 attempts) and
# open_close_drawer (80) recorded at 128 px, measured-catalog banks of 10 seeds, the tiny config's stage 1
# (3000 steps) and VPTwin-Core and the action-only baseline (4500 stage-2 steps each, the same seed), replayed
# with copy-last and sim-seed0 on the val and test splits, scored and tabled.
#
#   bash scripts/predictor_results.sh OUT      # about 3.5 hours on a 2-core CPU: the families side by side
#   bash scripts/predictor_results.sh OUT grasp_cup          # one family on both cores (2-2.5 hours each by
#   bash scripts/predictor_results.sh OUT open_close_drawer  # bench_predictor.txt's rates), so each fits a
#                                                            # session; the tables cover the families OUT holds
# One family alone trains stage 1 on two torch threads, then its two stage-2 models side by side on one thread
# each (1.5-1.8x the throughput of one after the other on two: results/predictor/bench_jobs.txt; the thread
# count moves the weights by < 1e-8: threads_determinism.txt); VPTwin-Core's stage 2 logs to
# OUT/<family>/models/vptwin.log.
#
# Re-running after an interruption redoes nothing finished: the recording is published when whole, rollouts and
# replays skip what they already made, and a training stage cut short goes on from its last checkpoint
# (every 500 steps) to the weights of a run in one go. Each family's output goes to OUT/<family>.log.
# SMOKE=1 runs the same steps at a toy size (8 attempts, 32 px, 3 seeds, 4 steps per stage) in minutes.
set -euo pipefail
OUT=${1:?usage: bash scripts/predictor_results.sh OUT [grasp_cup|open_close_drawer]}
ONLY=${2:-}
case $ONLY in
  ""|grasp_cup|open_close_drawer) ;;
  *) echo "predictor_results.sh: unknown family '$ONLY' (grasp_cup or open_close_drawer)" >&2; exit 2 ;;
esac
HERE=$(cd "$(dirname "$0")/.." && pwd)
V="$HERE/.venv/bin/vptwin"
PY="$HERE/.venv/bin/python"
export MUJOCO_GL=${MUJOCO_GL:-egl} OMP_NUM_THREADS=1
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
if [ "${SMOKE:-0}" = 1 ]; then
  GRASP=8 DRAWER=8 SIZE=32 SEEDS=3 STEPS1=4 STEPS2=4
else
  GRASP=100 DRAWER=80 SIZE=128 SEEDS=10 STEPS1=3000 STEPS2=4500
fi
# one family alone gets both cores: two torch threads per training run, two rollout workers
if [ -n "$ONLY" ]; then THREADS=2; else THREADS=1; fi

# train DIR STAGE STEPS ARGS...: nothing when the stage is finished, --resume when a run was cut short
train() {
  local dir=$1 stage=$2 steps=$3 state
  shift 3
  state=$("$PY" - "$dir" "$stage" "$steps" <<'EOF'
import sys
from pathlib import Path
from vptwin_rt.errors import VPTwinError
from vptwin_rt.predictor import checkpoint as ckpt
folder, stage, steps = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
try:
    record = ckpt.read_manifest(folder)["stages"].get(str(stage)) or {}
except VPTwinError:
    record = {}
finished = record.get("steps") == steps and (folder / ckpt.weights_file(stage)).is_file()
print("finished" if finished else "resume" if ckpt.resumable_steps(folder, stage, steps) else "fresh")
EOF
)
  case $state in
    finished) echo "== $dir: stage $stage finished" ;;
    resume) "$V" train --stage "$stage" --out "$dir" --steps "$steps" "$@" --resume ;;
    fresh) "$V" train --stage "$stage" --out "$dir" --steps "$steps" "$@" ;;
  esac
}

# stage2 FAMILY DIR NAME CONTEXT: one stage-2 model on one thread
stage2() {
  train "$2/models/$3" 2 "$STEPS2" --family "$1" --logs "$2/real" --context "$4" --stage1 "$2/models/core" --threads 1
}

family() {
  local F=$1 N=$2 D="$OUT/$1"
  mkdir -p "$D"
  rm -f "$D/replayed"
  if [ ! -d "$D/real" ]; then
    rm -rf "$D/real.partial"
    "$V" record --family "$F" --episodes "$N" --size "$SIZE" --seed 0 --out "$D/real.partial"
    mv "$D/real.partial" "$D/real"
  fi
  "$V" rollouts "$D/real" --setting measured-catalog --seeds "$SEEDS" --workers "$THREADS"
  train "$D/models/core" 1 "$STEPS1" --family "$F" --logs "$D/real" --threads "$THREADS"
  if [ -n "$ONLY" ]; then
    stage2 "$F" "$D" vptwin sim > "$D/models/vptwin.log" 2>&1 &
    local vptwin=$!
    stage2 "$F" "$D" iws none
    wait $vptwin || { echo "VPTwin-Core stage 2 failed: see $D/models/vptwin.log" >&2; return 1; }
  else
    stage2 "$F" "$D" vptwin sim
    stage2 "$F" "$D" iws none
  fi
  for split in val test; do
    "$V" replay "$D/real" --predictor "$D/models/vptwin" --name vptwin --out "$D/pred-$split" --split "$split"
    "$V" replay "$D/real" --predictor "$D/models/iws" --name iws --out "$D/pred-$split" --split "$split"
    "$V" replay "$D/real" --predictor copy-last --name copy-last --out "$D/pred-$split" --split "$split"
    "$V" replay "$D/real" --predictor sim-seed0 --name sim-seed0 --out "$D/pred-$split" --split "$split"
    "$V" eval "$D/pred-$split" --db "$D/metrics.duckdb" --skip-unavailable
  done
  touch "$D/replayed"  # every step above finished: the tables may read this family
}

declare -A ATTEMPTS=([grasp_cup]=$GRASP [open_close_drawer]=$DRAWER)
pids=()
for F in ${ONLY:-grasp_cup open_close_drawer}; do
  family "$F" "${ATTEMPTS[$F]}" > "$OUT/$F.log" 2>&1 &
  pids+=("$F:$!")
done
failed=0
for job in "${pids[@]}"; do
  wait "${job#*:}" || { echo "${job%%:*} failed: see $OUT/${job%%:*}.log" >&2; failed=1; }
done
[ $failed = 0 ] || exit 1

# the tables cover every family whose replays are finished in OUT (the other may come from a later run)
done_families=()
for F in grasp_cup open_close_drawer; do
  [ -f "$OUT/$F/replayed" ] && done_families+=("$F")
done
cd "$HERE"
B="$PY benchmarks/predictor_results.py"
for F in "${done_families[@]}"; do
  $B recon --checkpoint "$OUT/$F/models/core" --logs "$OUT/$F/real" --split val,test --csv "$OUT/recon_$F.csv"
  $B progress --predictions "$OUT/$F/pred-test" --logs "$OUT/$F/real" --split test
  $B fit --checkpoint "$OUT/$F/models/vptwin" --logs "$OUT/$F/real"
  $B fit --checkpoint "$OUT/$F/models/iws" --logs "$OUT/$F/real"
done
dbs=()
for F in "${done_families[@]}"; do dbs+=("$OUT/$F/metrics.duckdb"); done
for split in val test; do
  $B episodes --db "${dbs[@]}" --split "$split" --csv "$OUT/episode_scores_$split.csv"
done
