#!/usr/bin/env bash
# The smooth-output screen of issue 33 item 1 (docs/training.md, "The smooth output in 2D"): the
# 2D long run's recipe (configs/pointmass2d-long.yaml, "control") against the same with the smooth
# prior and output_modes M (configs/experiments/pointmass2d-smooth-mM.yaml, "m12", "m16", "m24"),
# each trained on the learning-curve instrument until 1,200 training CPU seconds (--cpu-budget),
# a point every 240 CPU s, 32 tasks per split x K = 40 at 2 and 5 Euler steps, one torch thread,
# a constant learning rate after the warm-up (the lever screens' protocol: every run is at the
# same point of its schedule when it stops, whatever its step rate). M = 24 stands in for the
# issue's M = 8, which keeps too few experts valid (benchmarks/modes_probe2d.py).
#   benchmarks/smooth2d_screen.sh DATA OUT NAME...
#   e.g. benchmarks/smooth2d_screen.sh data/pointmass2d-small runs/screen2d control m12 m16 m24
# Runs the named configs one after another. Rerunning the same command resumes: a run whose
# curve has its budget point is skipped, one with an OUT/NAME/csv/version_*/checkpoints/
# last.ckpt continues from it (--resume), others start. SEED=S (default 0) seeds the weights and
# the training noise (--model.init_args.seed) and writes OUT/NAME-sS for S != 0. BUDGET,
# INTERVAL and TASKS override 1200, 240 and 32 (for a quick check of the script only). Report:
#   python benchmarks/lever_report.py OUT control m12 m16 m24 control-s1 m12-s1 m16-s1 m24-s1 \
#     --grid 240,480,720,960,1200
set -euo pipefail
DATA=$1; OUT=$2; shift 2
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=${PY:-python}
for NAME in "$@"; do
  case $NAME in
    control) CONFIG=configs/pointmass2d-long.yaml ;;
    m12|m16|m24) CONFIG=configs/experiments/pointmass2d-smooth-$NAME.yaml ;;
    *) echo "bf: error: unknown run $NAME (control, m12, m16, m24)" >&2; exit 2 ;;
  esac
  SEED=${SEED:-0}; DIR=$NAME; X=()
  [ "$SEED" != 0 ] && DIR=$NAME-s$SEED && X=(--model.init_args.seed "$SEED")
  RES=()
  if [ -f "$OUT/$DIR/curve.csv" ] && grep -q ',budget,' "$OUT/$DIR/curve.csv"; then
    echo "$OUT/$DIR: done (its budget point is in curve.csv)"; continue
  elif compgen -G "$OUT/$DIR/csv/version_*/checkpoints/last.ckpt" > /dev/null; then
    RES=(--resume)
  fi
  echo "$(date -u +%FT%TZ) $OUT/$DIR: $CONFIG seed $SEED ${RES[*]:-fresh}"
  $PY benchmarks/learning_curve.py --config "$CONFIG" --out "$OUT/$DIR" --clock cpu \
    --interval "${INTERVAL:-240}" --cpu-budget "${BUDGET:-1200}" --tasks "${TASKS:-32}" \
    --seed 0 "${RES[@]}" -- \
    --data.path "$DATA" --trainer.max_steps 100000 --trainer.max_time 00:04:00:00 \
    --model.init_args.lr_schedule constant --trainer.val_check_interval 1000 \
    --data.val_train_tasks 4 --data.val_unseen_tasks 4 "${X[@]}"
  echo "$(date -u +%FT%TZ) $OUT/$DIR: finished"
done
