#!/usr/bin/env bash
# The matched critic experiment of results/critic/ for one family at one sim-to-real gap, end to end and
# resumable (a re-run skips every finished step; the experiment itself resumes trial by trial):
#
#   bash scripts/critic_results.sh OUT FAMILY GAP          e.g. OUT=/work/exp/critic grasp_cup 1
#
# 1. record the family's demonstrations in the proxy-real world at this gap (the small bench's 28 attempts, 64 px)
# 2. their measured-catalog rollout banks (10 seeds) and counterfactual failures
# 3. stage 1, then the failure-aware VPTwin-Core (failmix, the small bench's 1500 + 1800 steps): b_vp's predictor
# 4. `vptwin critic spread` (the pool spread, on val), `vptwin critic run --split val`, `vptwin critic choose` (the
#    bank vote's m, on val), `vptwin critic run --split test`, `vptwin critic report`
#
# THREADS (default 2) sets the torch threads of training and of the predictor: 1 when two of these run side by side.
# DEVICE (default: none given, the CPU) is the --device of training and of the predictor, e.g. cuda or auto.
# VAL_TRIALS (default 30, the protocol's all) runs the protocol's first N val trials (a shorter val split when the
# session's time is short; the test split always runs whole).
# SMOKE=1 runs every step at a toy size (a few training steps, 2 trials a split, 2 candidates) to check the chain.
set -euo pipefail
OUT=${1:?usage: critic_results.sh OUT FAMILY GAP}
FAMILY=${2:?usage: critic_results.sh OUT FAMILY GAP}
GAP=${3:?usage: critic_results.sh OUT FAMILY GAP}
HERE="$(cd "$(dirname "$0")/.." && pwd)"
V="${VPTWIN:-$HERE/.venv/bin/vptwin}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
D="$OUT/$FAMILY/g$GAP"
mkdir -p "$D"
dev=(); [ -n "${DEVICE:-}" ] && dev=(--device "$DEVICE")
if [ "${SMOKE:-0}" = 1 ]; then
    ATTEMPTS=20; S1=4; S2=4; CONFIG=micro; TRIALS=(--trials 2 --candidates 2)  # 20: every variant has a train demo
else
    ATTEMPTS=28; S1=1500; S2=1800; CONFIG=tiny; TRIALS=()
fi
T=${THREADS:-2}
say() { echo "[$(date +%H:%M:%S)] $*"; }
done_mark() { [ -f "$D/.done-$1" ]; }
mark() { touch "$D/.done-$1"; }

if ! done_mark record; then
    say "record $FAMILY at gap $GAP"
    "$V" record --family "$FAMILY" --episodes "$ATTEMPTS" --size 64 --seed 0 --gap "$GAP" --out "$D/real"
    mark record
fi
if ! done_mark rollouts; then
    say "rollout banks"
    "$V" rollouts "$D/real" --setting measured-catalog --seeds 10 --workers 2
    mark rollouts
fi
if ! done_mark failures; then
    say "counterfactual failures"
    "$V" failures "$D"/real/*-[0-9][0-9][0-9][0-9].mcap --out "$D/failures" --setting measured-catalog --attempts 12 --workers 2
    mark failures
fi
if ! done_mark stage1; then
    say "stage 1"
    resume=(); [ -f "$D/models/failmix/config.json" ] && resume=(--resume)
    "$V" train --stage 1 --family "$FAMILY" --logs "$D"/real/*-[0-9][0-9][0-9][0-9].mcap --out "$D/models/failmix" --config "$CONFIG" \
        --steps "$S1" --image-size 64 --seed 0 --threads "$T" --quiet "${dev[@]}" "${resume[@]}"
    mark stage1
fi
if ! done_mark stage2; then
    say "stage 2 (failmix)"
    resume=(); [ -f "$D/.started-stage2" ] && resume=(--resume)
    touch "$D/.started-stage2"
    "$V" train --stage 2 --family "$FAMILY" --logs "$D"/real/*.rollouts-measured-catalog.mcap "$D/failures" --out "$D/models/failmix" \
        --context sim --failmix --steps "$S2" --seed 0 --threads "$T" --latent-cache "$D/latents" --quiet \
        "${dev[@]}" "${resume[@]}"
    mark stage2
fi
[ "${STOP_AFTER_MODEL:-0}" = 1 ] && { say "model built"; exit 0; }
common=(--family "$FAMILY" --gap "$GAP" --work "$D/critic")
pool=(--demos "$D/real" "${TRIALS[@]}")
if ! done_mark spread; then
    say "pool spread from val"
    if [ "${SMOKE:-0}" = 1 ]; then "$V" critic spread "${common[@]}" "${pool[@]}"
    else "$V" critic spread "${common[@]}" "${pool[@]}" --trials 10; fi
    mark spread
fi
say "critic experiment: val"
val=(); [ -n "${VAL_TRIALS:-}" ] && val=(--trials "$VAL_TRIALS")
"$V" critic run "${common[@]}" "${pool[@]}" --predictor "$D/models/failmix" --threads "$T" "${dev[@]}" --split val "${val[@]}"
say "thresholds from val"
"$V" critic choose "${common[@]}"
say "critic experiment: test"
"$V" critic run "${common[@]}" "${pool[@]}" --predictor "$D/models/failmix" --threads "$T" "${dev[@]}" --split test
say "report"
"$V" critic report "$D/critic" --out "$D/report"
say "done: $D/report"
