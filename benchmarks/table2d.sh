#!/usr/bin/env bash
# The PointMass2D tables of docs/results.md, end to end on the `small` tier:
# data -> train every method (same budget) -> evaluate (same tasks, same noise) -> bench.
#
#   bash benchmarks/table2d.sh              # everything (resumable: rerun to continue)
#   bash benchmarks/table2d.sh train        # only the training runs (and their float16 exports)
#   bash benchmarks/table2d.sh evaluate     # only the evaluations (needs the runs)
#   bash benchmarks/table2d.sh sweep|sigma|bench   # the omega sweep, the sigma runs, the latency
#   LANES=1 bash benchmarks/table2d.sh      # one training/evaluation at a time
#   BUDGET=360 bash benchmarks/table2d.sh recipe   # issue 11 item 6: the recipe applied to
#       BridgeFlow, FlowMP and MPD, two seeds each, BUDGET training CPU seconds per run
#       (RECIPE_SEEDS="1" for one seed: two invocations with different seeds may run side by side)
#
# Every step is resumable: a finished run (its planner.pt exists) is skipped, an interrupted run
# resumes from its last.ckpt, a finished evaluation (its JSON exists) is skipped. Runs go to
# runs/<method>, results to runs/table2d/*.json. One torch thread per process (OMP_NUM_THREADS=1):
# on 2 cores, LANES=2 processes side by side.
set -euo pipefail
cd "$(dirname "$0")/.."
BF=${BF:-.venv/bin/bf}
LANES=${LANES:-2}
DATA=${DATA:-data/pointmass2d-small}
TASKS=${TASKS:-100}
OUT=runs/table2d
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
mkdir -p "$OUT" logs
what=${1:-all}

# method  config  (training runs; mpd-prior is the mpd model sampled without cost guidance)
METHODS="bridgeflow:configs/pointmass2d.yaml
mpd:configs/baselines/mpd.yaml
flowmp:configs/baselines/flowmp.yaml
bridgeflow-no-canon:configs/baselines/bridgeflow-no-canon.yaml
flowmp-bb:configs/baselines/flowmp-bb.yaml
bridgeflow-no-ot:configs/baselines/bridgeflow-no-ot.yaml
flowmp-ot:configs/baselines/flowmp-ot.yaml
bridgeflow-global-ot:configs/baselines/bridgeflow-global-ot.yaml
bridgeflow-global-map:configs/baselines/bridgeflow-global-map.yaml"

run_dir() { echo "runs/$1"; }

train_one() {  # method:config[:extra fit arguments]
  local m=${1%%:*} rest=${1#*:} dir
  local cfg=${rest%%:*} extra=""
  [ "$rest" != "$cfg" ] && extra=${rest#*:}
  dir=$(run_dir "$m")
  local v=$dir/csv/version_0
  if [ -f "$v/planner.pt" ]; then echo "[train] $m: done ($v/planner.pt)"; return 0; fi
  local resume=()
  if [ -f "$v/checkpoints/last.ckpt" ]; then resume=(--ckpt_path "$v/checkpoints/last.ckpt"); fi
  echo "[train] $m: start $(date -u +%H:%M:%S) ${resume[*]:-}"
  # version 0 always: a resumed run continues in the same directory
  "$BF" fit --config "$cfg" --data.path "$DATA" --trainer.default_root_dir "$dir" \
      --trainer.logger.init_args.save_dir "$dir" --trainer.logger.init_args.version 0 \
      "${resume[@]}" $extra > "logs/train-$m.log" 2>&1
  echo "[train] $m: end $(date -u +%H:%M:%S)"
}
export -f train_one run_dir
export BF DATA

# the evaluated file of a method: its float16 export (what fixtures/checkpoints/table2d ships)
ckpt() { echo "$(run_dir "$1")/$1.pt"; }

export_one() {  # method:config[:extra] -> runs/<method>/<method>.pt (+ .manifest.json)
  local m=${1%%:*} rest=${1#*:} dir
  local cfg=${rest%%:*} extra=""
  [ "$rest" != "$cfg" ] && extra=" ${rest#*:}"
  dir=$(run_dir "$m")
  local src=$dir/csv/version_0/planner.pt
  [ -f "$(ckpt "$m")" ] && return 0
  [ -f "$src" ] || { echo "[export] $m: not trained yet ($src missing)"; return 0; }
  local steps
  steps=$(.venv/bin/python -c "import torch,sys;print(torch.load(sys.argv[1],weights_only=True)['info'].get('global_step'))" "$src")
  printf '{"method": "%s", "command": "bf fit --config %s --data.path %s%s", "global_step": %s, "data": "%s", "script": "benchmarks/table2d.sh"}' \
      "$m" "$cfg" "$DATA" "$extra" "$steps" "$DATA" > "$dir/info.json"
  .venv/bin/python fixtures/checkpoints/export_checkpoint.py "$src" "$(ckpt "$m")" --info "$dir/info.json"
}
export -f export_one

eval_one() {  # name split steps [extra args...]
  local name=$1 split=$2 steps=$3; shift 3
  local out=$OUT/$name-$split.json
  if [ -s "$out" ]; then echo "[eval] $name $split: done"; return 0; fi
  echo "[eval] $name $split steps $steps: start $(date -u +%H:%M:%S)"
  if "$BF" evaluate --data "$DATA" --split "$split" --steps "$steps" --candidates 40 \
      --tasks "$TASKS" --seed 0 --json --quiet "$@" > "$out.tmp" 2> "logs/eval-$name-$split.log"; then
    mv "$out.tmp" "$out"
  else
    echo "[eval] $name $split: FAILED, see logs/eval-$name-$split.log"; rm -f "$out.tmp"; return 0
  fi
  echo "[eval] $name $split: end $(date -u +%H:%M:%S)"
}
export -f eval_one ckpt
export OUT TASKS

if [ "$what" = all ] || [ "$what" = data ]; then
  if [ ! -f "$DATA/manifest.json" ]; then
    "$BF" generate --config configs/data/pointmass2d-small.yaml --workers "$LANES" --out "$DATA"
  fi
fi

if [ "$what" = all ] || [ "$what" = train ]; then
  echo "$METHODS" | xargs -P "$LANES" -I{} bash -c 'train_one "$@"' _ {}
fi

if [ "$what" = all ] || [ "$what" = train ] || [ "$what" = export ]; then
  echo "$METHODS" | while read -r line; do export_one "$line"; done
fi

if [ "$what" = all ] || [ "$what" = evaluate ]; then
  # name|split|steps|checkpoint args   (one line per evaluation; LANES at a time)
  JOBS=""
  for split in train unseen se2; do
    JOBS+="bridgeflow|$split|2,3,4,5|--checkpoint bridgeflow=$(ckpt bridgeflow)
mpd|$split|5,15|--checkpoint mpd=$(ckpt mpd)
mpd-prior|$split|15|--checkpoint mpd-prior=$(ckpt mpd) --unguided mpd-prior
flowmp|$split|2,5|--checkpoint flowmp=$(ckpt flowmp)
flowmp-bb|$split|2,5|--checkpoint flowmp-bb=$(ckpt flowmp-bb)
flowmp-ot|$split|2,5|--checkpoint flowmp-ot=$(ckpt flowmp-ot)
bridgeflow-no-canon|$split|2,5|--checkpoint bridgeflow-no-canon=$(ckpt bridgeflow-no-canon)
"
  done
  # the canonicalized ablations are SE(2)-equivariant by construction: train and unseen only
  for split in train unseen; do
    for m in bridgeflow-no-ot bridgeflow-global-ot bridgeflow-global-map; do
      JOBS+="$m|$split|2,5|--checkpoint $m=$(ckpt $m)
"
    done
  done
  # a reference row, not part of the equal-budget comparison: the shipped default planner
  # (fixtures/checkpoints/pointmass2d-small.pt: 5000 steps on the same 40 training scenes with 8
  # tasks each; the first 8 unseen scenes of this tier are its unseen scenes too)
  JOBS+="bridgeflow-5000|train|2,5|--checkpoint bridgeflow-5000=fixtures/checkpoints/pointmass2d-small.pt
bridgeflow-5000|unseen|2,5|--checkpoint bridgeflow-5000=fixtures/checkpoints/pointmass2d-small.pt
"
  # the optional repair, as separate rows next to the pure planner's
  JOBS+="bridgeflow-repair|train|2,5|--checkpoint bridgeflow=$(ckpt bridgeflow) --repair 5
bridgeflow-repair|unseen|2,5|--checkpoint bridgeflow=$(ckpt bridgeflow) --repair 5
"
  printf '%s' "$JOBS" | xargs -P "$LANES" -I{} bash -c \
      'IFS="|" read -r n s k a <<< "$1"; eval_one "$n" "$s" "$k" $a' _ {}
fi

if [ "$what" = all ] || [ "$what" = sweep ]; then
  # guidance weight, chosen on held-out choices only: unseen scenes, seed 1 (the table uses seed 0)
  for w in 1 1.5 2 3; do
    f=$OUT/omega-$w.json
    [ -s "$f" ] || { "$BF" evaluate --data "$DATA" --split unseen --steps 2 --candidates 40 \
        --tasks 50 --seed 1 --omega "$w" --json --quiet \
        --checkpoint "bridgeflow=$(ckpt bridgeflow)" > "$f.tmp" && mv "$f.tmp" "$f"; }
  done
fi

if [ "$what" = all ] || [ "$what" = sigma ]; then
  # the prior scale is a training setting: one BridgeFlow run per value, same budget, scored on
  # the held-out choices of the omega sweep (unseen scenes, seed 1, 50 tasks, 2 steps);
  # sigma 0.5 is the bridgeflow run itself (omega-1.json)
  SIGMAS="sigma-0.25:configs/pointmass2d.yaml:--model.sigma 0.25
sigma-1.0:configs/pointmass2d.yaml:--model.sigma 1.0"
  echo "$SIGMAS" | xargs -P "$LANES" -I{} bash -c 'train_one "$@"' _ {}
  echo "$SIGMAS" | while read -r line; do export_one "$line"; done
  for s in 0.25 1.0; do
    f=$OUT/sigma-$s.json
    [ -s "$f" ] || { "$BF" evaluate --data "$DATA" --split unseen --steps 2 --candidates 40 \
        --tasks 50 --seed 1 --json --quiet --checkpoint "sigma-$s=$(ckpt sigma-$s)" > "$f.tmp" \
        && mv "$f.tmp" "$f"; }
  done
fi

if [ "$what" = recipe ]; then
  # The winning recipe of docs/training.md ("Recipe levers at equal CPU time") applied to every
  # method where it applies: the FlowMP-sized silu network and the signed distance's gradient
  # channels for all three, the pinned-random-walk prior for BridgeFlow only (FlowMP's prior is a
  # Gaussian, MPD's objective stays epsilon prediction). Equal budget = equal training CPU seconds
  # (the learning-curve instrument's --cpu-budget), constant learning rate after warm-up (every
  # method at the same point of its schedule whatever its step rate), seeds 0 and 1 (weights and
  # training noise). Runs: runs/recipe/<method>-s<seed>; float16 exports next to them; rows in
  # runs/table2d/recipe/recipe-<method>-s<seed>-<split>.json
  # (python benchmarks/table2d_report.py runs/table2d prints their table and the targets).
  BUDGET=${BUDGET:-360}
  SMALL="--model.init_args.base_width 16 --model.init_args.map_width 8 --model.init_args.cond_dim 64 --model.init_args.activation silu"
  GRAD="--model.init_args.space.init_args.map_channels [occupancy,sdf,sdf_dx,sdf_dy]"
  RUNS=""
  for seed in ${RECIPE_SEEDS:-0 1}; do
    RUNS+="bridgeflow-s$seed|configs/pointmass2d.yaml|$seed|--model.init_args.prior_correlation walk
flowmp-s$seed|configs/baselines/flowmp.yaml|$seed|
mpd-s$seed|configs/baselines/mpd.yaml|$seed|
"
  done
  recipe_train() {  # name config seed extra
    local dir=runs/recipe/$1
    if [ -f "$dir/$1.pt" ]; then echo "[recipe] $1: done"; return 0; fi
    local res=()
    ls "$dir"/csv/version_*/checkpoints/last.ckpt > /dev/null 2>&1 && res=(--resume)
    echo "[recipe] $1: start $(date -u +%H:%M:%S) ${res[*]:-}"
    "${PY:-.venv/bin/python}" benchmarks/learning_curve.py --config "$2" --out "$dir" --clock cpu \
        --interval "$BUDGET" --cpu-budget "$BUDGET" --tasks 16 --steps 5 --seed 0 "${res[@]}" -- \
        --data.path "$DATA" --model.init_args.seed "$3" --trainer.max_steps 200000 \
        --trainer.max_time 00:04:00:00 --model.init_args.lr_schedule constant \
        --trainer.val_check_interval 100000 --data.val_train_tasks 4 --data.val_unseen_tasks 4 \
        $SMALL $GRAD $4 > "logs/recipe-$1.log" 2>&1 \
        || { echo "[recipe] $1: FAILED, see logs/recipe-$1.log"; return 1; }
    local src
    src=$(ls "$dir"/csv/version_*/planner.pt 2> /dev/null | sort -V | tail -1)
    [ -n "$src" ] || { echo "[recipe] $1: no planner.pt in $dir/csv"; return 1; }
    local steps
    steps=$("${PY:-.venv/bin/python}" -c "import torch,sys;print(torch.load(sys.argv[1],weights_only=True)['info'].get('global_step'))" "$src")
    printf '{"method": "%s", "command": "BUDGET=%s bash benchmarks/table2d.sh recipe (learning_curve.py --config %s --cpu-budget %s, seed %s, overrides: %s %s %s)", "global_step": %s, "train_cpu_s": %s, "data": "%s", "script": "benchmarks/table2d.sh recipe"}' \
        "$1" "$BUDGET" "$2" "$BUDGET" "$3" "$SMALL" "$GRAD" "$4" "$steps" "$BUDGET" "$DATA" > "$dir/info.json"
    "${PY:-.venv/bin/python}" fixtures/checkpoints/export_checkpoint.py "$src" "$dir/$1.pt" --info "$dir/info.json"
    echo "[recipe] $1: end $(date -u +%H:%M:%S)"
  }
  export -f recipe_train
  export BUDGET SMALL GRAD
  printf '%s' "$RUNS" | xargs -P "$LANES" -I{} bash -c \
      'IFS="|" read -r n c s x <<< "$1"; recipe_train "$n" "$c" "$s" "$x"' _ {}
  JOBS=""
  for seed in ${RECIPE_SEEDS:-0 1}; do
    for split in train unseen; do
      JOBS+="recipe-bridgeflow-s$seed|$split|2,5|--checkpoint bridgeflow=runs/recipe/bridgeflow-s$seed/bridgeflow-s$seed.pt
recipe-flowmp-s$seed|$split|2,5|--checkpoint flowmp=runs/recipe/flowmp-s$seed/flowmp-s$seed.pt
recipe-mpd-s$seed|$split|15|--checkpoint mpd=runs/recipe/mpd-s$seed/mpd-s$seed.pt
"
    done
  done
  OUT=$OUT/recipe; mkdir -p "$OUT"; export OUT
  printf '%s' "$JOBS" | xargs -P "$LANES" -I{} bash -c \
      'IFS="|" read -r n s k a <<< "$1"; eval_one "$n" "$s" "$k" $a' _ {}
fi

if [ "$what" = all ] || [ "$what" = bench ]; then
  if [ ! -s "$OUT/bench.json" ]; then
    "$BF" bench --json --checkpoint "bridgeflow=$(ckpt bridgeflow)" \
        --checkpoint "flowmp=$(ckpt flowmp)" --checkpoint "mpd=$(ckpt mpd)" > "$OUT/bench.json.tmp"
    mv "$OUT/bench.json.tmp" "$OUT/bench.json"
  fi
fi
echo "results in $OUT"
