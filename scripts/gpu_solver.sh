#!/usr/bin/env bash
# The contact solver's iterations against success and cost, in as few GPU calls as the lease allows
# (docs/environment.md "Solver iterations"; docs/benchmarks.md "Solver iterations").
#
# One call runs the ITEMS in order and stops starting new ones when the next would not end before
# DEADLINE seconds (counted from this script's start); what finished is in $OUT at once, so a call
# cut short keeps it. Pass the items not yet done to the next call. An item is KIND:S/L with
# S = env.solver_iterations, L = env.ls_iterations:
#   eval:S/L      the paper grid of MODEL (the shipped teacher) with that solver
#                 (`psc eval --set env.solver_iterations=S --set env.ls_iterations=L`)
#   physics:S/L   env steps/s of the env alone at 8192 envs (jax_pipeline.bench physics)
#   train:S/L     `psc train` PSC at 8192 envs for BENCH_ITERS iterations: the whole loop's env steps/s
#
#   DEADLINE=560 ITEMS="eval:3/6 eval:4/6 physics:2/4 physics:3/6" bash scripts/gpu_solver.sh
#       carry [".whl", ".gpu"], timeout_s 600
#   LOCAL=1 ITEMS="eval:3/6" SETS="--set eval.num_envs=12 …" bash scripts/gpu_solver.sh   (CPU rehearsal)
#
# $OUT: solver_summary.md (the tables so far, rewritten after every item), solver_log.txt,
# solver_done.txt (the items that finished), eval_solverS_lsL_summary.json per eval, versions.txt.
set -euo pipefail
T0=$(date +%s)
cd "$(dirname "$0")/.."
source scripts/gpu_env.sh  # OUT, RUNS, PSC, prefix; installs the carried wheels
RUNS="${SOLVER_RUNS:-$RUNS/solver}"
mkdir -p "$RUNS"
exec > >(tee -a "$OUT/solver_log.txt") 2>&1
gpu_versions "$OUT/versions.txt"
DEADLINE="${DEADLINE:-560}"
MODEL="${MODEL:-models/psc_anymal_d_fixed_task_seed13_it3000}"
CONFIG="${CONFIG:-configs/anymal_d_rough.toml}"
BENCH_ITERS="${BENCH_ITERS:-28}"
py=python3; [ "${LOCAL:-0}" = 1 ] && py="$prefix/bin/python"
ITEMS="${ITEMS:-eval:3/6 eval:4/6 physics:2/4 physics:3/6 physics:4/6 physics:6/8 train:2/4 train:4/6 train:3/6 train:6/8 eval:2/4 eval:6/8}"
read -r -a extra <<< "${SETS:-}"  # LOCAL rehearsals shrink the work: SETS="--set eval.num_envs=12 …"

# Seconds an item needs on an H100/H200, compilation included (measured 2026-12-24: a paper-grid
# condition took ≈ 18 s at 2/4, 46–51 s at 6/8; physics compiles in ≈ 40 s; the loop's first
# iteration ≈ 60 s). An item is started only if this much time is left.
estimate() {  # kind S
  case "$1" in
    eval) echo $(( 60 + 6 * (8 + 7 * $2) )) ;;
    physics) echo 60 ;;
    train) echo $(( 75 + BENCH_ITERS * (1 + $2 / 4) )) ;;
  esac
}
for item in $ITEMS; do
  kind=${item%%:*} s=${item#*:}; sl=${s%/*} ls=${s#*/}
  left=$(( DEADLINE - ($(date +%s) - T0) ))
  need=$(estimate "$kind" "$sl")
  if [ "$left" -lt "$need" ]; then echo "=== skipped $item: ${left} s left, needs about ${need} s"; continue; fi
  solver=(--set env.solver_iterations="$sl" --set env.ls_iterations="$ls")
  echo "=== $item ($(date -u +%H:%M:%S), ${left} s left)"
  start=$(date +%s); rc=0
  case "$kind" in
  eval)
    rm -rf "$RUNS/eval_$sl-$ls"
    timeout --signal=TERM "$left" "$PSC" eval --model "$MODEL" --venv "$prefix" --out "$RUNS/eval_$sl-$ls" \
      "${solver[@]}" --set runtime.preallocate=false --set runtime.cache_dir="$JAX_COMPILATION_CACHE_DIR" \
      "${extra[@]}" || rc=$?
    cp "$RUNS/eval_$sl-$ls/summary.json" "$OUT/eval_solver${sl}_ls${ls}_summary.json" 2>/dev/null || rc=${rc/#0/1} ;;
  physics)
    timeout --signal=TERM "$left" "$py" -m jax_pipeline.bench physics "$CONFIG" "${PHYSICS_ENVS:-8192}" \
      "${solver[@]}" > "$RUNS/physics_$sl-$ls.txt" || rc=$?
    cat "$RUNS/physics_$sl-$ls.txt" ;;
  train)
    timeout --signal=TERM "$left" "$PSC" train --config "$CONFIG" --venv "$prefix" --out "$RUNS/train_$sl-$ls" \
      --overwrite --set curriculum.method=psc --set env.num_envs="${TRAIN_ENVS:-8192}" \
      --set run.iterations="$BENCH_ITERS" --set run.checkpoint_every=1000 --set run.episode_log=false \
      --set runtime.preallocate=false --set runtime.cache_dir="$JAX_COMPILATION_CACHE_DIR" "${solver[@]}" \
      "${extra[@]}" 2>&1 | tail -n 3 || rc=$? ;;
  *) echo "unknown item $item (eval|physics|train):S/L"; rc=2 ;;
  esac
  echo "=== $item: exit $rc, $(( $(date +%s) - start )) s"
  [ "$rc" = 0 ] && echo "$item $(( $(date +%s) - start ))" >> "$OUT/solver_done.txt"
  "$py" scripts/summarize_gpu.py "$RUNS" solver > "$OUT/solver_summary.md" || true
done
cat "$OUT/solver_summary.md"
