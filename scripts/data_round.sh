#!/usr/bin/env bash
# One round of training data that outlives the machine: generate SCENES new scenes, fine-tune the
# model from the last committed round (round 0: from the shipped weights) on them, and write the
# result to checkpoints/rounds/ (3 MB, to be committed) with a line in its ledger. The data itself
# (0.47 GB per 1,000 scenes, gitignored) may be lost with the machine afterwards: the next round
# starts from the committed checkpoint on new seeds, so N rounds have trained on N x SCENES scenes.
#
#   bash scripts/data_round.sh                     # the next round (from the ledger), 300 scenes
#   ROUND=0 SCENES=4 STEPS=5 OUT=out/rounds DATA=out/rounds/data RUNS=out/rounds/runs bash scripts/data_round.sh   # a quick look
#
# Seeds: from SEED on, each round after the last one in the ledger (SEED 200000: clear of v1 training 100000.., v2 100000..102499,
# calibration 500000.., evaluation 1000000..). Each stage resumes (datagen and train --resume).
# Settings: ROUND SCENES=300 STEPS=1500 SEED=200000 JOBS=2 THREADS=2 OUT=checkpoints/rounds DATA=data/rounds RUNS=runs/rounds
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
mkdir -p "$OUT"
if [ -z "${ROUND:-}" ]; then ROUND=$( [ -f "$LEDGER" ] && wc -l < "$LEDGER" | tr -d ' ' || echo 0 ); fi
if [ "$ROUND" -eq 0 ]; then INIT=acevis/core/model/weights/ace_nbv.pt; else INIT="$OUT/ace_nbv_r$((ROUND - 1)).pt"; fi
[ -f "$INIT" ] || { echo "data_round: round $ROUND starts from $INIT, which is missing (run round $((ROUND - 1)) first)" >&2; exit 1; }
# the seeds follow the last round's (whatever SCENES it used), so no scene is trained on twice
LAST=$( [ -f "$LEDGER" ] && "$PY" -c 'import json,sys; print(max([json.loads(l)["seeds"][1] for l in open(sys.argv[1]) if l.strip()] or [-1]))' "$LEDGER" || echo -1 )
if [ "$LAST" -ge 0 ]; then FIRST=$((LAST + 1)); else FIRST=$((SEED + ROUND * SCENES)); fi
if [ -f "$LEDGER" ] && grep -q "\"round\": $ROUND," "$LEDGER"; then
    echo "data_round: round $ROUND is in $LEDGER already ($OUT/ace_nbv_r$ROUND.pt): nothing to do"; exit 0
fi

stop_children() { local pids; pids=$(jobs -p); [ -z "$pids" ] || kill $pids 2>/dev/null || true; }
trap 'stop_children; exit 130' INT TERM
trap 'stop_children' EXIT
run() { "$@" & wait $!; }
say() { printf '\n== %s: %s\n' "$(date -u +%H:%M:%S)" "$*"; }

say "round $ROUND: datagen $SCENES scenes from seed $FIRST into $DATA/r$ROUND"
run "$ACEVIS" datagen --scenes "$SCENES" --seed "$FIRST" --out "$DATA/r$ROUND" --workers "$JOBS"
say "round $ROUND: fine-tune $INIT for $STEPS steps"
run "$ACEVIS" train --data "$DATA/r$ROUND" --out "$RUNS/r$ROUND" --init-from "$INIT" --resume \
    --max-steps "$STEPS" --epochs 100000 --grasps-per-sample 32 --rays-per-sample 64 --lr-schedule plateau \
    --lr-patience 3 --max-steps-per-epoch 300 --threads "$THREADS" --quiet
BEST="$RUNS/r$ROUND/best.pt"
[ -f "$BEST" ] || { echo "data_round: training wrote no $BEST" >&2; exit 1; }
say "round $ROUND: the round's held-out scenes, before and after"
run "$ACEVIS" train --data "$DATA/r$ROUND" --out "$RUNS/r$ROUND/eval_init" --evaluate "$INIT" --quiet \
    > "$RUNS/r$ROUND/eval_init.txt"
run "$ACEVIS" train --data "$DATA/r$ROUND" --out "$RUNS/r$ROUND/eval_best" --evaluate "$BEST" --quiet \
    > "$RUNS/r$ROUND/eval_best.txt"
cp "$BEST" "$OUT/ace_nbv_r$ROUND.pt"
(cd "$OUT" && sha256sum "ace_nbv_r$ROUND.pt" > "ace_nbv_r$ROUND.pt.sha256")
"$PY" - "$ROUND" "$FIRST" "$SCENES" "$STEPS" "$INIT" "$OUT/ace_nbv_r$ROUND.pt" "$RUNS/r$ROUND" >> "$LEDGER" <<'EOF'
import json, sys
from pathlib import Path
from acevis.core.model.checkpoint import read_metadata
rnd, first, scenes, steps, init, ck, run_dir = sys.argv[1:]
meta = read_metadata(ck)["meta"]
def held_out(name):  # the JSON block that `acevis train --evaluate` prints first
    text = Path(run_dir, f"eval_{name}.txt").read_text()
    m = json.loads(text[: text.index("\n}") + 2])
    return {k: m.get(k) for k in ("auc", "top1", "top1_oracle", "val_samples", "depth_l1_unseen_target_m")}
evals = {k: held_out(k) for k in ("init", "best")}
print(json.dumps({"round": int(rnd), "seeds": [int(first), int(first) + int(scenes) - 1], "steps": int(steps),
                  "init": init, "checkpoint": ck, "step": meta.get("step"), "data_hash": meta.get("data_hash"),
                  "val_auc": (meta.get("metrics") or {}).get("auc"), "held_out": evals}))
EOF
say "round $ROUND done: $OUT/ace_nbv_r$ROUND.pt (commit it and $LEDGER); the next round: bash scripts/data_round.sh"
exit 0
}
