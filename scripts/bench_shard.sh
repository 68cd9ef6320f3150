#!/usr/bin/env bash
# One family's shard of the small bench (results/bench-small/<family>/), resumable: a re-run finds the finished
# steps in OUT's cache and goes on from the last checkpoint of an interrupted training step.
#
#   bash scripts/bench_shard.sh OUT FAMILY        e.g. OUT=/work/exp/bench grasp_cup
#
# Runs `vptwin bench --scale small --families FAMILY --jobs 2 --planner-trials 30 --out OUT/FAMILY` (the planning
# trials run on grasp_cup and open_close_drawer only), whose last step packs OUT/FAMILY/shard, then copies the
# shard into results/bench-small/FAMILY/ with the command and the wall time, and re-assembles the report from
# every committed shard (`vptwin report --shards`). Commit results/bench-small afterwards. One shard is sized to
# finish within a session here (about 40 minutes for a family without ablations, 2-3 hours for grasp_cup and
# open_close_drawer, with their three training seeds and the ablations).
# SCALE=micro DEST=/tmp/shards runs the chain at CI size into another folder (a check of the script).
set -euo pipefail
OUT=${1:?usage: bench_shard.sh OUT FAMILY}
FAMILY=${2:?usage: bench_shard.sh OUT FAMILY}
HERE="$(cd "$(dirname "$0")/.." && pwd)"
V="${VPTWIN:-$HERE/.venv/bin/vptwin}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
SCALE=${SCALE:-small}
ROOT="${DEST:-$HERE/results/bench-small}"
RUN="$OUT/$FAMILY"
DEST="$ROOT/$FAMILY"
mkdir -p "$RUN"
started=$(date -u +%FT%TZ)
"$V" bench --scale "$SCALE" --families "$FAMILY" --jobs 2 --planner-trials 30 --out "$RUN"
mkdir -p "$ROOT"
rm -rf "$DEST.partial"
cp -r "$RUN/shard" "$DEST.partial"
cat > "$DEST.partial/COMMAND.txt" <<EOF
# $(uname -n), $(nproc) cores; this run of scripts/bench_shard.sh started $started, finished $(date -u +%FT%TZ)
# (a resumed run counts from its last start; every step's own wall time is in shard.json and report/report.md)
$( [ "$SCALE" = small ] || echo "SCALE=$SCALE ")bash scripts/bench_shard.sh $OUT $FAMILY
EOF
rm -rf "$DEST" && mv "$DEST.partial" "$DEST"
shards=()
for d in "$ROOT"/*/; do [ -f "$d/shard.json" ] && shards+=("${d%/}"); done
"$V" report --shards "${shards[@]}" --out "$ROOT"
echo "shard $DEST written; report: $ROOT/report.md (commit it with the shard)"
