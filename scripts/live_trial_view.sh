#!/usr/bin/env bash
# A saved Rerun recording of a planning trial running through the runtime nodes, as `vptwin view --bus` shows it
# (docs/runtime.md "The live view of a trial"; committed as docs/live_trial.rrd):
#
#   bash scripts/live_trial_view.sh [OUT.rrd]          default docs/live_trial.rrd
#
# 1. eight grasp_cup demonstrations in the proxy-real world (32 px), for the motion note
# 2. `vptwin up`: robot (proxy-real), sim pool, predictor (sim-seed0, a reference predictor: no training) and judge
#    (the offline rules) on a Unix socket
# 3. `vptwin view --bus --save OUT.rrd`, then `vptwin plan --bus --critic` (one trial, 2 seeds, 32 px: critic mode
#    plans every substage and executes, so the camera has the executed frames); the view stops once it is done
# 64 s on two busy cores (2026-12-25), the trial's planning 15 s of it; 1.6 MB. The recording holds the camera, the
# joint and action plots, every candidate's seed clips and predicted frames (32 px, frame by frame), its plan, chunk
# and verdict, and the blueprint the view built (tests/test_live_trial.py reads it back).
set -euo pipefail
HERE="$(cd "$(dirname "$0")/.." && pwd)"
OUT="$(realpath -m "${1:-$HERE/docs/live_trial.rrd}")"
V="${VPTWIN:-$HERE/.venv/bin/vptwin}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
D="$(mktemp -d)"
EP="unixsock-stream/$D/bus.sock"
pids=()
trap 'for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait; rm -rf "$D"' EXIT

$V record --family grasp_cup --episodes 8 --size 32 --seed 0 --out "$D/demos"
$V up --nodes robot,sim,predictor,judge --predictor sim-seed0 --listen "$EP" --session live 2>"$D/up.log" &
pids+=($!)
until grep -q "^up:" "$D/up.log"; do  # every node ready
    kill -0 "${pids[0]}" 2>/dev/null || { cat "$D/up.log"; exit 1; }
    sleep 0.5
done
$V view --bus "$EP" --session live --save "$OUT" &
view=$!
pids+=($view)
sleep 3  # the view's subscriber is declared before the trial starts publishing
$V plan --family grasp_cup --trials 1 --placement left --seeds 2 --size 32 --out "$D/trials" --demos "$D/demos" \
    --bus "$EP" --session live --reference-predictor --critic
sleep 2  # the last samples reach the view
kill -INT "$view"
wait "$view"
ls -l "$OUT"
