#!/usr/bin/env bash
# The recipe-lever runs of issue 11 (docs/training.md, "Recipe levers at equal CPU time"): each
# lever is today's default recipe (configs/pointmass2d.yaml) with one override, trained on the
# learning-curve instrument until 1,200 training CPU seconds (--cpu-budget), points every 240 CPU
# seconds, 32 tasks per split x K = 40, one torch thread, constant learning rate after warm-up
# (so every run is at the same point of its schedule whatever its step rate).
#   benchmarks/levers.sh DATA OUT NAME...     e.g. benchmarks/levers.sh data/pointmass2d-levers runs/levers base walk
# Runs the named levers one after another (start several invocations to use several cores);
# RESUME=1 resumes each from its newest last.ckpt; SEED=S (default 0) seeds the weights and the
# training noise (--model.init_args.seed) and writes OUT/NAME-sS for S != 0; CURVE_DATA=DIR takes
# the curve's tasks from another dataset (--curve-data: two data tiers on the same tasks). Names:
# see the case below. Report:
#   python benchmarks/lever_report.py OUT base walk ... [--png docs/figures/levers-recipe.png]
set -euo pipefail
DATA=$1; OUT=$2; shift 2
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY=${PY:-python}
GRAD='[occupancy, sdf, sdf_dx, sdf_dy]'
for NAME in "$@"; do
  case $NAME in
    base)      X=() ;;
    hinge)     X=(--model.init_args.collision_weight 1.0) ;;
    x1)        X=(--model.init_args.prediction x1) ;;
    walk)      X=(--model.init_args.prior_correlation walk) ;;
    walk-s1)   X=(--model.init_args.prior_correlation walk --model.init_args.seed 1) ;;
    smooth)    X=(--model.init_args.prior_correlation smooth) ;;
    grad)      X=(--model.init_args.space.init_args.map_channels "$GRAD") ;;
    time)      X=(--model.init_args.time_sampling sampler) ;;
    small)     X=(--model.init_args.base_width 16 --model.init_args.map_width 8
                  --model.init_args.cond_dim 64 --model.init_args.activation silu) ;;
    walk-grad) X=(--model.init_args.prior_correlation walk
                  --model.init_args.space.init_args.map_channels "$GRAD") ;;
    # the long run's recipe (walk-small-grad) and single changes of it
    *-small-grad)
               PRIOR=walk; [ "$NAME" = smooth-small-grad ] && PRIOR=smooth
               X=(--model.init_args.prior_correlation "$PRIOR"
                  --model.init_args.base_width 16 --model.init_args.map_width 8
                  --model.init_args.cond_dim 64 --model.init_args.activation silu
                  --model.init_args.space.init_args.map_channels "$GRAD")
               case $NAME in
                 walk-small-grad|smooth-small-grad) ;;
                 logit-small-grad) X+=(--model.init_args.time_sampling logit_normal) ;;
                 # a 3 x 3 patch of the raw map around each waypoint, one cell apart
                 patch-small-grad) X+=(--model.init_args.space.init_args.waypoint_patch 3) ;;
                 # 8 tasks x 16 trajectories: the same 128 per step, larger OT groups
                 m16-small-grad) X+=(--data.tasks_per_batch 8 --data.trajectories_per_task 16) ;;
                 lr1e3-small-grad) X+=(--model.init_args.lr 0.001) ;;
                 sigma03-small-grad) X+=(--model.init_args.sigma 0.3) ;;
                 *) echo "bf: error: unknown lever $NAME" >&2; exit 2 ;;
               esac
               ;;
    *) echo "bf: error: unknown lever $NAME" >&2; exit 2 ;;
  esac
  RES=${RESUME:+--resume}
  SEED=${SEED:-0}; DIR=$NAME; [ "$SEED" != 0 ] && DIR=$NAME-s$SEED
  [ "$SEED" != 0 ] && X+=(--model.init_args.seed "$SEED")
  $PY benchmarks/learning_curve.py --config configs/pointmass2d.yaml --out "$OUT/$DIR" \
    --clock cpu --interval 240 --cpu-budget 1200 --tasks 32 --seed 0 $RES \
    ${CURVE_DATA:+--curve-data "$CURVE_DATA"} -- \
    --data.path "$DATA" --trainer.max_steps 100000 --trainer.max_time 00:04:00:00 \
    --model.init_args.lr_schedule constant --trainer.val_check_interval 1000 \
    --data.val_train_tasks 4 --data.val_unseen_tasks 4 "${X[@]}"
done
