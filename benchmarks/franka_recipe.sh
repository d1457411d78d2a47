#!/usr/bin/env bash
# Issue 11 item 6, the arm: the 2D screen's winning recipe applied to the Franka table of
# docs/results.md section 5 (same data, same 2,000 steps per method, same evaluation), where it
# applies: the pinned-random-walk bridge prior (BridgeFlow only) and silu activations (all three).
# The arm's networks already have the FlowMP size (base_width 16, map_width 8, cond_dim 64); the
# sdf-gradient channels and the collision hinge are planar only (the arm's batch carries no scene
# geometry), so they do not apply.
#
#   bash benchmarks/franka_recipe.sh [DATA]      # default data/franka-small; resumable
#   FIT_ARGS="--trainer.max_steps 3" ...          # extra bf fit arguments (a smoke run)
#   VARIANT=default bash benchmarks/franka_recipe.sh   # the control: today's configs unchanged
#
# Runs: runs/franka-<variant>/<method> (planner: csv/version_0/franka-planner.pt); rows:
# runs/franka-<variant>/eval-<method>.json (bf evaluate --json, K = 16, seed 0, train/unseen/seen).
set -euo pipefail
cd "$(dirname "$0")/.."
BF=${BF:-.venv/bin/bf}
DATA=${1:-data/franka-small}
VARIANT=${VARIANT:-recipe}
OUT=runs/franka-$VARIANT
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "$OUT" logs
SILU="--model.init_args.activation silu"
WALK="--model.init_args.prior_correlation walk"
case $VARIANT in
  recipe) ;;
  default) SILU=""; WALK="" ;;
  *) echo "bf: error: VARIANT must be recipe or default, got $VARIANT" >&2; exit 2 ;;
esac
RUNS="bridgeflow|configs/franka.yaml|2,10|$WALK $SILU
flowmp|configs/baselines/franka-flowmp.yaml|2,10|$SILU
mpd|configs/baselines/franka-mpd.yaml|10,15|$SILU"
while IFS="|" read -r m cfg steps extra; do
  dir=$OUT/$m; v=$dir/csv/version_0
  if [ ! -f "$v/franka-planner.pt" ]; then
    res=()
    [ -f "$v/checkpoints/last.ckpt" ] && res=(--ckpt_path "$v/checkpoints/last.ckpt")
    echo "[train] $m: start $(date -u +%H:%M:%S) ${res[*]:-}"
    # shellcheck disable=SC2086
    "$BF" fit --config "$cfg" --data.path "$DATA" --trainer.default_root_dir "$dir" \
        --trainer.logger.init_args.save_dir "$dir" --trainer.logger.init_args.version 0 \
        "${res[@]}" $extra ${FIT_ARGS:-} > "logs/franka-$VARIANT-$m.log" 2>&1
    echo "[train] $m: end $(date -u +%H:%M:%S)"
  fi
  f=$OUT/eval-$m.json
  if [ ! -s "$f" ]; then
    "$BF" evaluate --data "$DATA" --candidates 16 --seed 0 --split train,unseen,seen \
        --steps "$steps" --checkpoint "$m=$v/franka-planner.pt" --json --quiet > "$f.tmp"
    mv "$f.tmp" "$f"
    echo "[eval] $m: done $(date -u +%H:%M:%S)"
  fi
done <<< "$RUNS"
echo "results in $OUT"
