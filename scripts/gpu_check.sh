#!/usr/bin/env bash
# The GPU check of issue 40, in a few minutes on one GPU: record a few grasp_cup episodes, train a short tiny
# stage 1 on the GPU in float32 (training seeds 0 and 1: their spread is the run-to-run noise) and in bf16
# autocast (seed 0), score the reconstructions of the val frames (3 decoder jumps, on the CPU: a checkpoint
# trained on the GPU loads anywhere) and compare them (the condition: bf16 within 0.1 dB of float32), then time
# inference and training with benchmarks/bench_predictor.py for the tiny and the paper config in both
# precisions at SIZE (and the tiny config at 64 px, the small bench's size), and bf16 against float32 in one run
# (benchmarks/bench_precision.py). Everything lands under OUT, to be copied to results/predictor/:
#
#   bash scripts/gpu_check.sh OUT                     # DEVICE=cuda (default): fails in one line without a GPU
#   DEVICE=cpu SMOKE=1 bash scripts/gpu_check.sh OUT  # the same steps at a toy size on the CPU (a dry run)
#
#   OUT/summary.txt           the machine, the reconstruction PSNRs and the verdict, each timing run's lines
#   OUT/precision.csv         the reconstruction rows (one per checkpoint and number of jumps)
#   OUT/bench_<config>_<precision>[_<size>].txt, OUT/bench_precision.txt, OUT/train_<run>.json, OUT/log.txt
#   (every command and its output)
#
# Knobs (environment): DEVICE (cuda), EPISODES recorded (12), SIZE px (128), STEPS of stage 1 (1500), THREADS of
# torch on the CPU side (4), PAPER=0 to skip the paper config's timings.
set -euo pipefail
OUT=${1:?usage: bash scripts/gpu_check.sh OUT   (DEVICE=cpu SMOKE=1 for a dry run on the CPU)}
HERE=$(cd "$(dirname "$0")/.." && pwd)
PY=${PYTHON:-$HERE/.venv/bin/python}
[ -x "$PY" ] || PY=python3
DEVICE=${DEVICE:-cuda}
if [ "${SMOKE:-0}" = 1 ]; then
  EPISODES=${EPISODES:-8} SIZE=${SIZE:-32} STEPS=${STEPS:-4} PAPER=${PAPER:-0}
  BENCH=(--frames 4 --repeats 1 --stage2-steps 2)
else
  EPISODES=${EPISODES:-12} SIZE=${SIZE:-128} STEPS=${STEPS:-1500} PAPER=${PAPER:-1}
  BENCH=()
fi
THREADS=${THREADS:-4}
export MUJOCO_GL=${MUJOCO_GL:-egl} PYTHONPATH="$HERE${PYTHONPATH:+:$PYTHONPATH}"

# The device first: without it, one line and nothing written.
if ! where=$("$PY" -c "
import sys
try:
    import torch
    from vptwin_rt.device import resolve_device
    from vptwin_rt.errors import VPTwinError
except ImportError as exc:
    sys.exit(f'{sys.executable} cannot import the project ({exc}): run scripts/setup.sh or set PYTHON')
try:
    d = resolve_device(sys.argv[1])
except VPTwinError as exc:
    sys.exit(str(exc))
print(f'{d} ({torch.cuda.get_device_name(d)})' if d.type == 'cuda' else str(d))
" "$DEVICE" 2>&1); then
  echo "gpu_check.sh: $where; run it on a GPU machine (or DEVICE=cpu SMOKE=1 for a dry run on the CPU)" >&2
  exit 1
fi
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
LOG="$OUT/log.txt"
: > "$LOG"
V=("$PY" -m vptwin_rt.cli)
run() {  # run ARGS...: the command and its output into the log, stopping the script when it fails
  echo "\$ $*" >> "$LOG"
  "$@" >> "$LOG" 2>&1 || { echo "gpu_check.sh: failed: $* (see $LOG)" >&2; exit 1; }
}
started=$(date +%s)
echo "== $where; $EPISODES episodes at $SIZE px, $STEPS stage-1 steps (log: $LOG)"

echo "== record"
run "${V[@]}" record --family grasp_cup --episodes "$EPISODES" --size "$SIZE" --out "$OUT/real"

echo "== stage 1 on $DEVICE: float32 (seeds 0 and 1) and bf16 (seed 0)"
for spec in float32:0 float32:1 bf16:0; do
  precision=${spec%:*} seed=${spec#*:}
  name="${precision}-s$seed"
  rm -rf "$OUT/stage1-$name"  # a fresh run each time (the figures are this run's)
  echo "\$ vptwin train --stage 1 ... --device $DEVICE --precision $precision --seed $seed" >> "$LOG"
  "${V[@]}" train --stage 1 --family grasp_cup --logs "$OUT/real" --out "$OUT/stage1-$name" --config tiny \
    --steps "$STEPS" --seed "$seed" --device "$DEVICE" --precision "$precision" --threads "$THREADS" --quiet \
    --json > "$OUT/train_$name.json" 2>> "$LOG" || { echo "gpu_check.sh: training $name failed (see $LOG)" >&2; exit 1; }
done

echo "== reconstruction of the val frames (on the CPU)"
rm -f "$OUT"/recon_*.csv
for name in float32-s0 float32-s1 bf16-s0; do
  run "$PY" "$HERE/benchmarks/predictor_results.py" recon --checkpoint "$OUT/stage1-$name" --logs "$OUT/real" \
    --split val --every 2 --jumps 1,3 --threads "$THREADS" --csv "$OUT/recon_$name.csv"
done

echo "== timings (benchmarks/bench_predictor.py, bench_precision.py)"
bench() {  # bench FILE SCRIPT ARGS...: the script's output into OUT/FILE (and the log)
  local file="$OUT/$1" script=$2
  shift 2
  echo "\$ benchmarks/$script $*" > "$file"
  "$PY" "$HERE/benchmarks/$script" "$@" >> "$file" 2>> "$LOG" || {
    echo "gpu_check.sh: failed: benchmarks/$script $* (see $LOG)" >&2; exit 1; }
  cat "$file" >> "$LOG"
}
runs=(tiny:float32:"$SIZE" tiny:bf16:"$SIZE")
[ "$SIZE" != 64 ] && runs+=(tiny:float32:64)
[ "$PAPER" = 1 ] && runs+=(paper:float32:"$SIZE" paper:bf16:"$SIZE")
for run in "${runs[@]}"; do
  IFS=: read -r config precision size <<< "$run"
  extra=()
  [ "$config" = paper ] && extra=(--stage2-steps 10)
  name="bench_${config}_$precision$([ "$size" = "$SIZE" ] || echo "_$size").txt"
  bench "$name" bench_predictor.py --device "$DEVICE" --config "$config" --precision "$precision" --size "$size" \
    --threads "$THREADS" "${BENCH[@]}" "${extra[@]}"
done
bench bench_precision.txt bench_precision.py --device "$DEVICE" --size "$SIZE" --threads "$THREADS" \
  --rounds "$([ "${SMOKE:-0}" = 1 ] && echo 1 || echo 6)"

"$PY" - "$OUT" "$where" "$STEPS" "$(( $(date +%s) - started ))" <<'EOF'
"""The summary: the reconstruction rows, bf16 against float32 (and the seeds' spread), the timing lines."""
import csv
import json
import sys
from pathlib import Path

out, where, steps, seconds = Path(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
rows = []
for name in ("float32-s0", "float32-s1", "bf16-s0"):
    train = json.loads((out / f"train_{name}.json").read_text())
    for row in csv.DictReader((out / f"recon_{name}.csv").open()):
        rows.append({"run": name, "jumps": int(row["jumps"]), "frames": int(row["frames"]), "psnr": float(row["psnr"]),
                     "ssim": float(row["ssim"]), "train_steps_per_s": train["steps_per_second"],
                     "final_loss": round(train["final_loss"], 5)})
with (out / "precision.csv").open("w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
psnr = {(r["run"], r["jumps"]): r["psnr"] for r in rows}
lines = [f"gpu_check.sh on {where}: tiny stage 1, {steps} steps, val reconstruction (benchmarks/predictor_results.py "
         f"recon --every 2), {seconds} s in all", ""]
lines += [f"  {r['run']:11s} {r['jumps']} jump(s): PSNR {r['psnr']:6.2f} dB  SSIM {r['ssim']:.4f}  "
          f"({r['frames']} frames; trained at {r['train_steps_per_s']} steps/s, final loss {r['final_loss']})"
          for r in rows]
gap = psnr[("bf16-s0", 3)] - psnr[("float32-s0", 3)]
spread = psnr[("float32-s1", 3)] - psnr[("float32-s0", 3)]
verdict = "within" if abs(gap) <= 0.1 else "NOT within"
lines += ["", f"bf16 - float32 (seed 0, 3 jumps): {gap:+.2f} dB: {verdict} 0.1 dB; float32 seed 1 - seed 0: "
          f"{spread:+.2f} dB (the run-to-run spread)", ""]
for path in sorted(out.glob("bench_*.txt")):
    lines += [f"{path.name}:", *path.read_text().splitlines(), ""]
(out / "summary.txt").write_text("\n".join(lines))
print("\n".join(lines))
EOF
