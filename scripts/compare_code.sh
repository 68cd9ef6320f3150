#!/usr/bin/env bash
# Does this checkout compute what commit REV computed? A code version (vptwin_rt/provenance.py) hashes the package
# trees, so any later commit to them names a new version even where no result moves; this runs each computing
# step of a bench shard with both codes on the same inputs and compares what they wrote.
#
#   bash scripts/compare_code.sh REV RUN        e.g. cdc45ef /work/exp/shards/place_cube_drawer
#
# RUN is one family's bench folder made by REV (`vptwin bench --families F --out RUN`: its real/ and models/).
# With each code: record one episode, build a 3-seed rollout bank of one of RUN's episodes, train 20 steps of
# stage 1 and of stage 2 on RUN's train logs, replay RUN's trained VPTwin-Core on RUN's test episodes and score
# the predictions. Recordings, banks and checkpoints are compared byte for byte (cmp), the scores value for value
# (every metric of every row). Prints one line per step, SAME or DIFFERS, and exits non-zero on a difference.
# About 4 minutes on two cores; the work goes to a temporary folder, removed afterwards.
set -euo pipefail
REV=${1:?usage: compare_code.sh REV RUN}
RUN=$(cd "${2:?usage: compare_code.sh REV RUN}" 2>/dev/null && pwd) || { echo "compare_code: no folder $2" >&2; exit 2; }
HERE="$(cd "$(dirname "$0")/.." && pwd)"
PY="$HERE/.venv/bin/python"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
FAMILY=$(find "$RUN/models" -mindepth 1 -maxdepth 1 -type d -printf "%f\n" 2>/dev/null | head -1 || true)
[ -n "$FAMILY" ] || { echo "compare_code: $RUN/models holds no family's models" >&2; exit 2; }
MODEL="$RUN/models/$FAMILY/measured-catalog/vptwin-s0"
[ -f "$MODEL/stage2.safetensors" ] || { echo "compare_code: no VPTwin-Core model at $MODEL" >&2; exit 2; }
WORK=$(mktemp -d)
trap 'git -C "$HERE" worktree remove --force "$WORK/rev" >/dev/null 2>&1 || true; rm -rf "$WORK"' EXIT
git -C "$HERE" worktree add --detach "$WORK/rev" "$REV" >/dev/null 2>&1 \
  || { echo "compare_code: cannot check out $REV" >&2; exit 2; }

# The run's episode logs and their measured-catalog banks by split, read once from each recording's metadata.
mapfile -t EPISODES < <("$PY" - "$RUN/real" <<'EOF'
import sys
from pathlib import Path
from replay import expand_logs, open_log
from schemas.artifacts import bank_path, is_derived
real = Path(sys.argv[1])
for path in expand_logs([real]):
    if not is_derived(path) and path.parent == real:
        with open_log(path) as log:
            print(log.meta.split, path, bank_path(path, "measured-catalog"))
EOF
)
TRAIN=() TRAIN_BANKS=() TEST_BANKS=()
for row in "${EPISODES[@]}"; do
  read -r split log bank <<<"$row"
  case $split in
    train) TRAIN+=("$log"); TRAIN_BANKS+=("$bank") ;;
    test) TEST_BANKS+=("$bank") ;;
  esac
done
[ ${#TRAIN[@]} -gt 0 ] && [ ${#TEST_BANKS[@]} -gt 0 ] \
  || { echo "compare_code: no train and test episodes in $RUN/real" >&2; exit 2; }

run_with() {  # run_with CODE_ROOT OUT: every step with the code at CODE_ROOT
  local out=$2 v=(env PYTHONPATH="$1" "$PY" -m vptwin_rt.cli)
  mkdir -p "$out/bank"
  # From OUT: `python -m` puts the working directory first on the path, ahead of PYTHONPATH.
  cd "$out"
  local ran; ran=$(env PYTHONPATH="$1" "$PY" -c 'import vptwin_rt.provenance as p, pathlib as q
print(p.code_version(), q.Path(p.__file__).parent.parent)')
  echo "  ${ran% *} from ${ran#* }"
  "${v[@]}" record --family "$FAMILY" --episodes 1 --out "$out/real" --seed 0 --size 64 >/dev/null
  cp "${TRAIN[0]}" "$out/bank/"
  "${v[@]}" rollouts "$out/bank" --setting measured-catalog --seeds 3 --workers 1 >/dev/null
  "${v[@]}" train --stage 1 --family "$FAMILY" --logs "${TRAIN[@]}" --out "$out/s1" --steps 20 --seed 0 --quiet >/dev/null
  "${v[@]}" train --stage 2 --family "$FAMILY" --logs "${TRAIN_BANKS[@]}" --out "$out/s2" --context sim --steps 20 --seed 0 \
    --stage1 "$out/s1" --latent-cache "$out/latents" --quiet >/dev/null
  "${v[@]}" replay "${TEST_BANKS[@]}" --predictor "$MODEL" --name vptwin --out "$out/pred" --setting measured-catalog \
    --split test --model vptwin --latent-cache "$out/latents" >/dev/null
  "${v[@]}" eval "$out/pred" --db "$out/metrics.duckdb" --skip-unavailable --size 64 >/dev/null
}

echo "compare_code: $FAMILY, this checkout against $REV (work in $WORK), $(date -u +%FT%TZ)"
run_with "$WORK/rev" "$WORK/a"
run_with "$HERE" "$WORK/b"
cd "$WORK"

status=0
same_bytes() {  # same_bytes LABEL RELATIVE_GLOB
  local label=$1 f rel differs=0 n=0
  while IFS= read -r f; do
    rel=${f#"$WORK/a/"}; n=$((n + 1))
    cmp -s "$f" "$WORK/b/$rel" || { differs=1; echo "  $rel differs"; }
  done < <(cd "$WORK/a" && find $2 -type f ! -name '*.log' ! -name '*.json' | sed "s|^|$WORK/a/|" | sort)
  [ "$n" -gt 0 ] || { echo "$label: NOTHING WRITTEN"; status=1; return; }
  if [ $differs = 0 ]; then echo "$label: SAME ($n files)"; else echo "$label: DIFFERS"; status=1; fi
}
same_bytes "record (1 episode)" real
same_bytes "rollout bank (3 seeds)" bank
same_bytes "stage 1 (20 steps)" s1
same_bytes "stage 2 (20 steps)" s2
"$PY" - "$WORK/a/metrics.duckdb" "$WORK/b/metrics.duckdb" "$RUN/metrics.duckdb" <<'EOF' || status=1
import sys
import duckdb
# Every score of every episode and frame; the prediction's path names the work folder, so it is left out.
QUERIES = {"episode_metrics": "select * exclude (pred_path) from episode_metrics",
           "frame_metrics": "select name, frame_index, step, t_ns, progress, mse, psnr, ssim, uiqi, lpips "
                            "from frame_metrics"}
tables = []
for path in sys.argv[1:3]:
    con = duckdb.connect(path, read_only=True)
    tables.append({t: sorted(con.execute(q).fetchall(), key=repr) for t, q in QUERIES.items()})
n = {t: len(rows) for t, rows in tables[0].items()}
same = all(n.values()) and tables[0] == tables[1]
print(f"replay + eval ({n['episode_metrics']} episode rows, {n['frame_metrics']} frame rows): "
      f"{'SAME' if same else 'DIFFERS'}")
# This checkout's scores of RUN's model against the ones RUN itself recorded for it.
con = duckdb.connect(sys.argv[3], read_only=True)
mine = duckdb.connect(sys.argv[2], read_only=True).execute(QUERIES["episode_metrics"]).fetchall()
def key(row):  # name, horizon, episode, family, setting, model, context_k, start, eval seed
    return row[:9]
keys = {key(r) for r in mine}
theirs = [r for r in con.execute(QUERIES["episode_metrics"] + " where name = 'vptwin' and setting = 'measured-catalog'")
          .fetchall() if key(r) in keys]
again = len(theirs) == len(mine) > 0 and sorted(theirs, key=repr) == sorted(mine, key=repr)
print(f"the run's own scores of its model ({len(theirs)} rows): {'SAME' if again else 'DIFFERS'}")
sys.exit(0 if same and again else 1)
EOF
echo "compare_code: $SECONDS s"
exit $status
