#!/usr/bin/env bash
# The arm's recipe levers at equal CPU time (docs/franka.md, "The arm's recipe"): each lever is
# configs/franka-long.yaml with the named parts of its recipe switched off, trained on the
# learning-curve instrument until CPU_BUDGET training CPU seconds (default 900), a point every
# INTERVAL (default 300), the DataModule's first 16 held-out A and 16 B/C/D tasks x K = 16, 2 and
# 10 Euler steps, one torch thread, constant learning rate after warm-up (every run at the same
# point of its schedule whatever its step rate).
#   benchmarks/franka_levers.sh DATA OUT NAME...   e.g. benchmarks/franka_levers.sh data/franka-medium runs/franka-levers base smooth feat recipe
# Names: base (independent prior, global map only, no hinge: the old arm recipe), smooth (the
# smooth prior), feat (smooth + per-waypoint features), recipe (feat + the collision hinge: the
# long run's recipe). RESUME=1 resumes each from its newest last.ckpt; FIT_ARGS adds bf fit
# arguments (a smoke run: FIT_ARGS="--data.val_train_tasks 1 --data.val_unseen_tasks 3"). Runs one after another
# (start several invocations to use several cores). Report:
#   python benchmarks/lever_report.py OUT base smooth feat recipe
set -euo pipefail
DATA=$1; OUT=$2; shift 2
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=${PY:-python}
OFF_SMOOTH=(--model.init_args.prior_correlation independent)
OFF_FEAT=(--model.init_args.space.init_args.waypoint_features false)
OFF_HINGE=(--model.init_args.collision_weight 0.0)
for NAME in "$@"; do
  case $NAME in
    base)   X=("${OFF_SMOOTH[@]}" "${OFF_FEAT[@]}" "${OFF_HINGE[@]}") ;;
    smooth) X=("${OFF_FEAT[@]}" "${OFF_HINGE[@]}") ;;
    feat)   X=("${OFF_HINGE[@]}") ;;
    recipe) X=() ;;
    *) echo "bf: error: unknown lever $NAME (base, smooth, feat, recipe)" >&2; exit 2 ;;
  esac
  RES=${RESUME:+--resume}
  $PY benchmarks/learning_curve.py --config configs/franka-long.yaml --out "$OUT/$NAME" \
    --clock cpu --interval "${INTERVAL:-300}" --cpu-budget "${CPU_BUDGET:-900}" --tasks 16 \
    --candidates 16 --steps 2 10 --seed 0 $RES -- \
    --data.path "$DATA" --trainer.max_steps 100000 \
    --model.init_args.lr_schedule constant --trainer.val_check_interval 100000 \
    "${X[@]}" ${FIT_ARGS:-}
done
