#!/usr/bin/env bash
# One round of training data that outlives the machine: generate SCENES new scenes, fine-tune the
# model from the last committed round (round 0: from the shipped weights) on them, and write the
# result to checkpoints/rounds/ (3 MB, gitignored) with a line in its ledger (tracked: commit it). The
# data itself (0.47 GB per 1,000 scenes, gitignored) may be lost with the machine afterwards: the next
# round starts from the previous round's checkpoint on new seeds, so N rounds have trained on N x SCENES
# scenes. Keep the checkpoint where the next round runs; record its sha256 in docs/history/checkpoints.md
# (the removed rounds' sha256 and commands are there); ship one by copying it to acevis/core/model/weights/.
#
#   bash scripts/data_round.sh                     # the next round (from the ledger), 300 scenes
#   ROUND=0 SCENES=4 STEPS=5 OUT=out/rounds DATA=out/rounds/data RUNS=out/rounds/runs bash scripts/data_round.sh   # a quick look
#   VARIANT=ace_nbv_no_nvs bash scripts/data_round.sh    # an ablation through the same rounds (same seeds, same steps)
#   APPROACH=push bash scripts/data_round.sh            # labels whose hand pushes through approach contacts, as the arm
#
# VARIANT (ace_nbv, ace_nbv_no_nvs, ace_nbv_no_geo_ray) names the model: an ablation's round N trains on
# the seeds of the full model's round N (its ledger line must exist; the data is regenerated if lost,
# shards are deterministic) from the ablation's round N-1 (round 0: its shipped weights), so Table 1's
# ablations are "retrained on the same data and budget".
#
# Seeds: from SEED on, each round after the last one in the ledger (SEED 200000: clear of v1 training 100000.., v2 100000..102499,
# calibration 500000.., evaluation 1000000..). Each stage resumes (datagen and train --resume).
# APPROACH (fail, push) is the labels' rule for a hand touching anything on the way in (acevis datagen
# --approach-contact; rounds 0-3 used fail, VGN's labels); an ablation's round takes its full model's.
# Settings: VARIANT=ace_nbv ROUND SCENES=300 STEPS=1500 SEED=200000 APPROACH=fail JOBS=2 THREADS=2 OUT=checkpoints/rounds DATA=data/rounds RUNS=runs/rounds
set -euo pipefail
cd "$(dirname "$0")/.."
{
SCENES=${SCENES:-300}
STEPS=${STEPS:-1500}
SEED=${SEED:-200000}
JOBS=${JOBS:-2}
THREADS=${THREADS:-2}
OUT=${OUT:-checkpoints/rounds}
DATA=${DATA:-data/rounds}
RUNS=${RUNS:-runs/rounds}
ACEVIS=${ACEVIS:-.venv/bin/acevis}
PY=${PY:-.venv/bin/python}
LEDGER="$OUT/ledger.jsonl"
VARIANT=${VARIANT:-ace_nbv}
APPROACH=${APPROACH:-fail}
case "$APPROACH" in fail|push) ;; *) echo "data_round: APPROACH must be fail or push, got '$APPROACH'" >&2; exit 2 ;; esac
case "$VARIANT" in
    ace_nbv) FLAGS=() ;;
    ace_nbv_no_nvs) FLAGS=(--no-use-nvs) ;;
    ace_nbv_no_geo_ray) FLAGS=(--no-use-geo-ray) ;;
    *) echo "data_round: VARIANT must be ace_nbv, ace_nbv_no_nvs or ace_nbv_no_geo_ray, got '$VARIANT'" >&2; exit 2 ;;
esac
mkdir -p "$OUT"
# ledger lines of one variant (lines without "variant" are the full model's, written before ablations had rounds)
lines() { [ -f "$LEDGER" ] && "$PY" -c 'import json,sys
for l in open(sys.argv[1]):
    if l.strip() and json.loads(l).get("variant", "ace_nbv") == sys.argv[2]: print(l.strip())' "$LEDGER" "$1" || true; }
if [ -z "${ROUND:-}" ]; then ROUND=$(lines "$VARIANT" | grep -c . || true); fi
if lines "$VARIANT" | grep -q "\"round\": $ROUND,"; then
    echo "data_round: round $ROUND of $VARIANT is in $LEDGER already ($OUT/${VARIANT}_r$ROUND.pt): nothing to do"; exit 0
fi
if [ "$ROUND" -eq 0 ]; then INIT="acevis/core/model/weights/$VARIANT.pt"; else INIT="$OUT/${VARIANT}_r$((ROUND - 1)).pt"; fi
[ -f "$INIT" ] || { echo "data_round: round $ROUND of $VARIANT starts from $INIT, which is missing (run round $((ROUND - 1)) first, or restore it: docs/history/checkpoints.md)" >&2; exit 1; }
if [ "$VARIANT" = ace_nbv ]; then
    # the seeds follow the last round's (whatever SCENES it used), so no scene is trained on twice
    LAST=$(lines ace_nbv | "$PY" -c 'import json,sys; print(max([json.loads(l)["seeds"][1] for l in sys.stdin if l.strip()] or [-1]))')
    if [ "$LAST" -ge 0 ]; then FIRST=$((LAST + 1)); else FIRST=$((SEED + ROUND * SCENES)); fi
else
    FULL=$(lines ace_nbv | grep "\"round\": $ROUND," || true)
    [ -n "$FULL" ] || { echo "data_round: $VARIANT round $ROUND trains on the full model's round $ROUND, which is not in $LEDGER (run: bash scripts/data_round.sh)" >&2; exit 1; }
    read -r FIRST SCENES STEPS APPROACH < <(echo "$FULL" | "$PY" -c 'import json,sys; d=json.loads(sys.stdin.read()); print(d["seeds"][0], d["seeds"][1]-d["seeds"][0]+1, d["steps"], d.get("approach_contact", "fail"))')
fi
RUN_DIR="$RUNS/r$ROUND"; [ "$VARIANT" = ace_nbv ] || RUN_DIR="$RUNS/r$ROUND-$VARIANT"
CKPT="$OUT/${VARIANT}_r$ROUND.pt"

stop_children() { local pids; pids=$(jobs -p); [ -z "$pids" ] || kill $pids 2>/dev/null || true; }
trap 'stop_children; exit 130' INT TERM
trap 'stop_children' EXIT
run() { "$@" & wait $!; }
say() { printf '\n== %s: %s\n' "$(date -u +%H:%M:%S)" "$*"; }

say "round $ROUND: datagen $SCENES scenes from seed $FIRST into $DATA/r$ROUND (approach contacts: $APPROACH)"
run "$ACEVIS" datagen --scenes "$SCENES" --seed "$FIRST" --out "$DATA/r$ROUND" --workers "$JOBS" --approach-contact "$APPROACH"
say "round $ROUND: fine-tune $INIT ($VARIANT) for $STEPS steps"
run "$ACEVIS" train --data "$DATA/r$ROUND" --out "$RUN_DIR" --init-from "$INIT" --resume ${FLAGS[@]+"${FLAGS[@]}"} \
    --max-steps "$STEPS" --epochs 100000 --grasps-per-sample 32 --rays-per-sample 64 --lr-schedule plateau \
    --lr-patience 3 --max-steps-per-epoch 300 --threads "$THREADS" --quiet
BEST="$RUN_DIR/best.pt"
[ -f "$BEST" ] || { echo "data_round: training wrote no $BEST" >&2; exit 1; }
say "round $ROUND: the round's held-out scenes, before and after"
run "$ACEVIS" train --data "$DATA/r$ROUND" --out "$RUN_DIR/eval_init" --evaluate "$INIT" --quiet ${FLAGS[@]+"${FLAGS[@]}"} \
    > "$RUN_DIR/eval_init.txt"
run "$ACEVIS" train --data "$DATA/r$ROUND" --out "$RUN_DIR/eval_best" --evaluate "$BEST" --quiet ${FLAGS[@]+"${FLAGS[@]}"} \
    > "$RUN_DIR/eval_best.txt"
cp "$BEST" "$CKPT"
(cd "$OUT" && sha256sum "$(basename "$CKPT")" > "$(basename "$CKPT").sha256")
"$PY" - "$ROUND" "$FIRST" "$SCENES" "$STEPS" "$INIT" "$CKPT" "$RUN_DIR" "$VARIANT" "$APPROACH" >> "$LEDGER" <<'EOF'
import json, sys
from pathlib import Path
from acevis.core.model.checkpoint import read_metadata
rnd, first, scenes, steps, init, ck, run_dir, variant, approach = sys.argv[1:]
meta = read_metadata(ck)["meta"]
def held_out(name):  # the JSON block that `acevis train --evaluate` prints first
    text = Path(run_dir, f"eval_{name}.txt").read_text()
    m = json.loads(text[: text.index("\n}") + 2])
    return {k: m.get(k) for k in ("auc", "top1", "top1_oracle", "val_samples", "depth_l1_unseen_target_m")}
evals = {k: held_out(k) for k in ("init", "best")}
print(json.dumps({"round": int(rnd), "variant": variant, "seeds": [int(first), int(first) + int(scenes) - 1], "steps": int(steps),
                  **({"approach_contact": approach} if approach != "fail" else {}),
                  "init": init, "checkpoint": ck, "step": meta.get("step"), "data_hash": meta.get("data_hash"),
                  "val_auc": (meta.get("metrics") or {}).get("auc"), "held_out": evals}))
EOF
say "round $ROUND of $VARIANT done: $CKPT (gitignored; commit $LEDGER); the next round: VARIANT=$VARIANT bash scripts/data_round.sh"
exit 0
}
