#!/usr/bin/env bash
# Reproduce the paper's Table 1 from nothing but this repository: data, the three models, their
# calibrations, and the 8-policy evaluation. Every stage resumes where it stopped (rerun the same
# command after a kill or on another day); a finished stage costs seconds on a rerun.
#
#   bash scripts/reproduce_table1.sh              # the paper's scale (days of one 2-core CPU)
#   SCENES=20 STEPS=50 CAL_SCENES=4 EPISODES=10 bash scripts/reproduce_table1.sh   # a quick look
#
# Stages (all outputs under OUT, default runs/reproduce; the data under DATA):
#   1. acevis datagen   SCENES labelled scenes (seeds SEED..) into DATA
#   2. acevis train     each model (full, no-geo-ray, no-nvs) fine-tuned from its shipped v1
#                       weights for STEPS steps on DATA, TRAIN_JOBS at once (default all 3: on 2
#                       cores that beats 2 + 1), 1 thread each
#   3. acevis calibrate each model on CAL_SCENES held-out scenes (view term): OUT/<variant>.pt
#   4. acevis eval      the 8 policies on EPISODES scenes with `--preset table1` (learned detector for
#                       every policy, candidate rings 0/15/30 deg, q_max 0.9, stop when no candidate
#                       is imagined better, q_min 0): OUT/table1/ (table.md, episodes.csv, plots);
#                       `acevis compare OUT/table1 --q-min 0,0.9` reads it at any q_min.
# Settings (environment): SCENES=2500 SEED=100000 DATA=data/ace_v2 STEPS=4000 CAL_SCENES=300
# EPISODES=400 JOBS=2 TRAIN_JOBS=3 OUT=runs/reproduce EVAL_ARGS="..." (more eval options, after the preset's:
# they win, e.g. EVAL_ARGS="--q-max 0.8").
set -euo pipefail
cd "$(dirname "$0")/.."
# The whole script is one block, read completely before it runs: editing this file while a run
# is under way cannot change what that run does next.
{

SCENES=${SCENES:-2500}
SEED=${SEED:-100000}
DATA=${DATA:-data/ace_v2}
STEPS=${STEPS:-4000}
CAL_SCENES=${CAL_SCENES:-300}
EPISODES=${EPISODES:-400}
JOBS=${JOBS:-2}
TRAIN_JOBS=${TRAIN_JOBS:-3}
OUT=${OUT:-runs/reproduce}
EVAL_ARGS=${EVAL_ARGS:-}
ACEVIS=${ACEVIS:-.venv/bin/acevis}
WEIGHTS=acevis/core/model/weights
VARIANTS=(full no-geo-ray no-nvs)

# child processes die with this script (Ctrl-C, kill, a failed stage): every stage runs in the
# background and is waited for, so a signal reaches the trap at once
stop_children() { local pids; pids=$(jobs -p); [ -z "$pids" ] || kill $pids 2>/dev/null || true; }
trap 'stop_children; exit 130' INT TERM
trap 'stop_children' EXIT

say() { printf '\n== %s: %s\n' "$(date -u +%H:%M:%S)" "$*"; }
run() { "$@" & wait $!; }
fail() { echo "reproduce_table1: $*" >&2; exit 1; }

init_of() { case $1 in full) echo "$WEIGHTS/ace_nbv.pt" ;; no-geo-ray) echo "$WEIGHTS/ace_nbv_no_geo_ray.pt" ;; no-nvs) echo "$WEIGHTS/ace_nbv_no_nvs.pt" ;; esac; }
flags_of() { case $1 in full) echo "" ;; no-geo-ray) echo "--no-use-geo-ray" ;; no-nvs) echo "--no-use-nvs" ;; esac; }

mkdir -p "$OUT"
say "1/4 datagen: $SCENES scenes from seed $SEED into $DATA"
run "$ACEVIS" datagen --scenes "$SCENES" --seed "$SEED" --out "$DATA" --workers "$JOBS"

say "2/4 train: ${VARIANTS[*]} fine-tuned from the shipped weights, $STEPS steps each, $TRAIN_JOBS at a time"
running=0
for v in "${VARIANTS[@]}"; do
    # shellcheck disable=SC2046
    "$ACEVIS" train --data "$DATA" --out "$OUT/train_$v" --init-from "$(init_of "$v")" $(flags_of "$v") --resume \
        --max-steps "$STEPS" --epochs 100000 --grasps-per-sample 32 --rays-per-sample 64 --lr-schedule plateau \
        --lr-patience 3 --max-steps-per-epoch 300 --threads 1 --quiet >> "$OUT/train_$v.log" 2>&1 &
    running=$((running + 1))
    if [ "$running" -ge "$TRAIN_JOBS" ]; then
        wait -n || fail "a training run failed: see $OUT/train_*.log"
        running=$((running - 1))
    fi
done
while [ "$running" -gt 0 ]; do
    wait -n || fail "a training run failed: see $OUT/train_*.log"
    running=$((running - 1))
done
for v in "${VARIANTS[@]}"; do
    test -f "$OUT/train_$v/best.pt" || fail "train $v wrote no best.pt: see $OUT/train_$v.log"
done

say "3/4 calibrate: $CAL_SCENES held-out scenes per model"
for v in "${VARIANTS[@]}"; do
    run "$ACEVIS" calibrate --checkpoint "$OUT/train_$v/best.pt" --scenes "$CAL_SCENES" --centre-sampling surface \
        --out "$OUT/calib_$v" --write "$OUT/$v.pt" --quiet
done

say "4/4 eval: the 8 policies of --preset table1, $EPISODES scenes each (--preset table1 $EVAL_ARGS)"
# shellcheck disable=SC2086
run "$ACEVIS" eval --preset table1 --episodes "$EPISODES" --workers "$JOBS" --out "$OUT/table1" \
    --policy-arg checkpoint="$OUT/full.pt" \
    --policy-arg ace-nbv-no-geo-ray.checkpoint="$OUT/no-geo-ray.pt" --policy-arg ace-nbv-no-nvs.checkpoint="$OUT/no-nvs.pt" \
    $EVAL_ARGS
say "done: $OUT/table1/table.md"
exit 0
}
