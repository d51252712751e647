#!/usr/bin/env bash
# After scripts/data_round.sh: calibrate round N's three models (full and the two ablations) on
# held-out scenes and evaluate them in Table 1 (the 8 policies, `--preset table1`), then the
# paired comparison ace-nbv vs top-view on more fresh scenes. Needs only the round's checkpoints
# (not its data; they are gitignored, so copy them along or restore them: docs/history/checkpoints.md).
#
#   bash scripts/ship_round.sh                    # the last round in the ledger: ~10 + 37 + 10 min on 2 cores
#   ROUND=1 CAL_SCENES=10 EPISODES=2 CONFIRM=0 OUT=out/ship bash scripts/ship_round.sh   # a quick look
#
# Writes (each stage resumes after a kill; a finished one is skipped on a rerun):
#   CKPTS/<variant>_rN_calibrated.pt (+ .sha256)   the calibrated checkpoints (ship: copy to acevis/core/model/weights/)
#   OUT/calib_rN_<variant>/                        samples.csv, calibration.json, reliability.png
#   OUT/table1-rN/                                 table.md, episodes.csv, plots (`acevis compare` reads it)
#   OUT/confirm-rN/                                top-view and ace-nbv on CONFIRM scenes from CONFIRM_SEED
# Settings: ROUND CAL_SCENES=300 EPISODES=400 CONFIRM=800 CONFIRM_SEED=1000800 JOBS=2 CKPTS=checkpoints/rounds OUT=runs
set -euo pipefail
cd "$(dirname "$0")/.."
{
CKPTS=${CKPTS:-checkpoints/rounds}
OUT=${OUT:-runs}
CAL_SCENES=${CAL_SCENES:-300}
EPISODES=${EPISODES:-400}
CONFIRM=${CONFIRM:-800}
CONFIRM_SEED=${CONFIRM_SEED:-1000800}
JOBS=${JOBS:-2}
ACEVIS=${ACEVIS:-.venv/bin/acevis}
PY=${PY:-.venv/bin/python}
LEDGER="$CKPTS/ledger.jsonl"
VARIANTS=(ace_nbv ace_nbv_no_nvs ace_nbv_no_geo_ray)
[ -f "$LEDGER" ] || { echo "ship_round: no ledger $LEDGER (run scripts/data_round.sh first)" >&2; exit 1; }
if [ -z "${ROUND:-}" ]; then
    ROUND=$("$PY" -c 'import json,sys
r = [json.loads(l)["round"] for l in open(sys.argv[1]) if l.strip() and json.loads(l).get("variant", "ace_nbv") == "ace_nbv"]
print(max(r) if r else -1)' "$LEDGER")
fi
for v in "${VARIANTS[@]}"; do
    [ -f "$CKPTS/${v}_r$ROUND.pt" ] || { echo "ship_round: $CKPTS/${v}_r$ROUND.pt is missing (run: VARIANT=$v bash scripts/data_round.sh; removed rounds: docs/history/checkpoints.md)" >&2; exit 1; }
done

stop_children() { local pids; pids=$(jobs -p); [ -z "$pids" ] || kill $pids 2>/dev/null || true; }
trap 'stop_children; exit 130' INT TERM
trap 'stop_children' EXIT
say() { printf '\n== %s: %s\n' "$(date -u +%H:%M:%S)" "$*"; }
mkdir -p "$OUT"

say "round $ROUND: calibrate the three models on $CAL_SCENES held-out scenes (side by side)"
pids=()
for v in "${VARIANTS[@]}"; do
    cal="$CKPTS/${v}_r${ROUND}_calibrated.pt"
    if [ -f "$cal" ]; then echo "$cal exists: skipped"; continue; fi
    "$ACEVIS" calibrate --checkpoint "$CKPTS/${v}_r$ROUND.pt" --scenes "$CAL_SCENES" --centre-sampling surface \
        --out "$OUT/calib_r${ROUND}_$v" --write "$cal" --quiet > "$OUT/calib_r${ROUND}_$v.log" 2>&1 &
    pids+=($!)
done
for p in ${pids[@]+"${pids[@]}"}; do wait "$p" || { echo "ship_round: a calibration failed (see $OUT/calib_r${ROUND}_*.log)" >&2; exit 1; }; done
for v in "${VARIANTS[@]}"; do grep -h "^calibrate:" "$OUT/calib_r${ROUND}_$v.log" 2>/dev/null || true; done

CK=(--policy-arg "checkpoint=$CKPTS/ace_nbv_r${ROUND}_calibrated.pt"
    --policy-arg "ace-nbv-no-nvs.checkpoint=$CKPTS/ace_nbv_no_nvs_r${ROUND}_calibrated.pt"
    --policy-arg "ace-nbv-no-geo-ray.checkpoint=$CKPTS/ace_nbv_no_geo_ray_r${ROUND}_calibrated.pt")
say "round $ROUND: Table 1, 8 policies x $EPISODES scenes"
"$ACEVIS" eval --preset table1 --episodes "$EPISODES" --workers "$JOBS" --out "$OUT/table1-r$ROUND" --quiet \
    "${CK[@]}" &   # no --policies: the preset's 8 rows
wait $!
if [ "$CONFIRM" -gt 0 ]; then
    say "round $ROUND: ace-nbv vs top-view on $CONFIRM more scenes from seed $CONFIRM_SEED"
    "$ACEVIS" eval --preset table1 --episodes "$CONFIRM" --workers "$JOBS" --seed-base "$CONFIRM_SEED" --quiet \
        --out "$OUT/confirm-r$ROUND" --policies top-view,ace-nbv --policy-arg "checkpoint=$CKPTS/ace_nbv_r${ROUND}_calibrated.pt" &
    wait $!
    "$ACEVIS" compare "$OUT/confirm-r$ROUND" --policies top-view,ace-nbv || true
fi
say "round $ROUND shipped to $OUT/table1-r$ROUND: to ship, copy $CKPTS/*_r${ROUND}_calibrated.pt to acevis/core/model/weights/; table: $OUT/table1-r$ROUND/table.md"
exit 0
}
