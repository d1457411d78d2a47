#!/usr/bin/env bash
# The GPU path of issue 11 (item 5), ready to fire: on a machine with one CUDA accelerator,
# generate the medium tier, train the best recipe measured on the CPU (configs/pointmass2d-long.yaml:
# the pinned-random-walk prior, the sdf-gradient map channels, the 0.38 M silu network; the recipe
# of the long run, docs/training.md "The long run"; plus the waypoint patch, RECIPE below) at the
# largest batch and step count whose training finishes in under 8 minutes, with the learning
# curve, and write the planner, the curve and the logs under $OUT.
#
#   OUT=/some/dir bash benchmarks/gpu_train.sh            # everything
#   OUT=/some/dir TRAIN_S=300 TASKS_PER_BATCH=32 bash benchmarks/gpu_train.sh
#
# NOT RUN YET: it was written in a session that had no accelerator machine, so it has only been
# checked for syntax (bash -n); the step-time calibration and the batch size are guesses until a
# first run. Nothing in the project depends on it (no test, no CI step, no other script).
#
# What it does:
#   1. bf generate the medium tier (configs/data/pointmass2d-medium.yaml, 400 + 40 scenes, about
#      17 CPU minutes: about 1-2 minutes with one worker per core) into $OUT/data (resumable);
#   2. calibrates the wall time of one optimiser step on the GPU: two short bf fit runs of
#      CAL_A and CAL_B steps, (t_B - t_A) / (CAL_B - CAL_A), so start-up costs cancel;
#   3. trains for MAX_STEPS = 0.85 * TRAIN_S / step_s steps (the cosine schedule is sized by
#      max_steps, so the run ends with its learning rate decayed; trainer.max_time is a guard at
#      TRAIN_S + 60 s) through benchmarks/learning_curve.py (curve points every CURVE_S seconds,
#      on the medium tier's train and unseen tasks: K = 40, 2 and 5 steps);
#   4. copies planner.pt, curve.csv and curve.png to $OUT, writes planner-sampling.pt (the same
#      weights with the shipped default's sampling settings) and $OUT/summary.txt.
# Logs: $OUT/logs/*.log. Rerunning with the same $OUT skips the data and resumes nothing else.
set -euo pipefail
cd "$(dirname "$0")/.."
: "${OUT:?set OUT to the output folder}"
PY=${PY:-python}
BF=${BF:-bf}
CONFIG=${CONFIG:-configs/pointmass2d-long.yaml}
# extra overrides on CONFIG (word-split on spaces). The default adds the one lever that won on
# the CPU since the long run (docs/training.md, "Recipe levers at equal CPU time": a 3 x 3 patch
# of the raw map around each waypoint, ahead on both seeds); RECIPE="" trains the long config as
# it is, e.g. CONFIG=configs/experiments/throughput-fast-r32.yaml RECIPE="--model.init_args.prior_correlation walk"
RECIPE=${RECIPE-"--model.init_args.space.init_args.waypoint_patch 3"}
TRAIN_S=${TRAIN_S:-420}             # training wall budget (seconds); the run must end under 480
TASKS_PER_BATCH=${TASKS_PER_BATCH:-64}
TRAJ_PER_TASK=${TRAJ_PER_TASK:-16}  # the medium tier has 20 experts per task
CURVE_S=${CURVE_S:-60}
CURVE_TASKS=${CURVE_TASKS:-32}
CAL_A=${CAL_A:-20}
CAL_B=${CAL_B:-120}
WORKERS=${WORKERS:-$(nproc)}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-4}
mkdir -p "$OUT/logs"
DATA=$OUT/data
t0=$(date +%s)

echo "[gpu_train] data -> $DATA ($WORKERS workers)"
"$BF" generate --config configs/data/pointmass2d-medium.yaml --workers "$WORKERS" --out "$DATA" \
    --no-progress --json > "$OUT/logs/generate.json" 2> "$OUT/logs/generate.log"
t_data=$(( $(date +%s) - t0 ))

FIT_ARGS=(--trainer.accelerator gpu --trainer.devices 1 --data.path "$DATA"
          --data.tasks_per_batch "$TASKS_PER_BATCH" --data.trajectories_per_task "$TRAJ_PER_TASK"
          --data.num_workers 0)
read -r -a RECIPE_ARGS <<< "$RECIPE"
FIT_ARGS+=("${RECIPE_ARGS[@]}")

calibrate() {  # $1 = steps; prints the wall seconds of a bf fit run of that many steps
    local s=$1 a b
    a=$(date +%s.%N)
    "$BF" fit --config "$CONFIG" "${FIT_ARGS[@]}" --trainer.max_steps "$s" \
        --trainer.limit_val_batches 0 \
        --trainer.default_root_dir "$OUT/calibrate-$s" \
        --trainer.logger.init_args.save_dir "$OUT/calibrate-$s" \
        > "$OUT/logs/calibrate-$s.log" 2>&1
    b=$(date +%s.%N)
    "$PY" -c "print($b - $a)"
}
echo "[gpu_train] calibrating the step time ($CAL_A and $CAL_B steps)"
ta=$(calibrate "$CAL_A")
tb=$(calibrate "$CAL_B")
step_s=$("$PY" -c "print(max(($tb - $ta) / ($CAL_B - $CAL_A), 1e-3))")
max_steps=$("$PY" -c "print(max(200, int(0.85 * $TRAIN_S / $step_s)))")
val_every=$(( max_steps / 8 > 50 ? max_steps / 8 : 50 ))
guard=$(printf '00:00:%02d:%02d' $(( (TRAIN_S + 60) / 60 )) $(( (TRAIN_S + 60) % 60 )))
echo "[gpu_train] step ${step_s}s -> max_steps $max_steps (batch $TASKS_PER_BATCH x $TRAJ_PER_TASK)"

t1=$(date +%s)
"$PY" benchmarks/learning_curve.py --config "$CONFIG" --out "$OUT/run" --interval "$CURVE_S" \
    --tasks "$CURVE_TASKS" --seed 0 -- "${FIT_ARGS[@]}" --trainer.max_steps "$max_steps" \
    --trainer.max_time "$guard" --trainer.val_check_interval "$val_every" \
    > "$OUT/logs/train.log" 2>&1
t_train=$(( $(date +%s) - t1 ))

planner=$(ls -t "$OUT"/run/csv/version_*/planner.pt | head -1)
cp "$planner" "$OUT/planner.pt"
# the same weights with the shipped default's sampling settings (docs/training.md, "Sampling
# levers"; the curve is at the training config's omega 1 and uniform grid)
"$PY" fixtures/checkpoints/export_checkpoint.py "$planner" "$OUT/planner-sampling.pt" \
    --set omega=2 --set 'step_omega=[[2,1.25]]' --set time_power=0.65 --set encode_map_once=true
cp "$OUT/run/curve.csv" "$OUT/run/curve.png" "$OUT/"
{
    echo "config $CONFIG; batch $TASKS_PER_BATCH x $TRAJ_PER_TASK; max_steps $max_steps"
    echo "step ${step_s} s (wall, calibrated); data ${t_data} s; training + curve ${t_train} s"
    nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv,noheader 2>/dev/null || true
    echo "last curve rows (split, steps, valid_rate, success_rate, collision_intensity):"
    tail -n 4 "$OUT/curve.csv"
} > "$OUT/summary.txt"
cat "$OUT/summary.txt"
