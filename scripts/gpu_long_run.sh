#!/usr/bin/env bash
# A paper-budget `psc train` run that continues across short GPU jobs on machines that keep nothing.
#
# Each call trains for TRAIN_SECONDS, then SIGTERM: psc finishes the iteration, writes a compact
# checkpoint (run.compact_checkpoints, ~17 MB at 8192 envs) and exits 130. The run dir comes back
# as $OUT/<name>.tgz.part_* without its bulky logs (allocation.jsonl, the TensorBoard files, the psc
# log, versions and any evaluation go to $OUT/extras_<name>_upto_<it>.tgz.part_*; episodes are not
# logged). The device returns files up to a size and a count limit (PART_SIZE parts of two archives stay
# under both). Put the run .tgz into .gpu/long/ before the next call
# and the next call — on a fresh machine — unpacks it and `psc resume`s (a call that follows the last
# within the machine's idle window finds the run dir still there and resumes it). When the run has finished
# (or with EVAL=1) it evaluates the last checkpoint on the six-condition grid (EVAL_SECONDS at most);
# EVAL=skip leaves evaluation to a later call (when training and evaluation don't fit one job). A
# finished run also comes back as a shipped model, $OUT/model_<name>_it<N>.tgz (`psc model`, a few
# MB): `psc eval --model` of it needs neither the run dir nor its optimizer and env state.
#
#   METHOD=psc SEED=13 TRAIN_SECONDS=500 scripts/gpu_long_run.sh     carry: [".whl", ".gpu"]
#
# MODE=distill does the same for a student (`psc distill`, configs/distill.toml): TEACHER is a
# teacher run dir or shipped model (default models/psc_anymal_d_fixed_task_seed13_it3000), METHOD the
# curriculum during distillation; the run dir travels with its teacher/ parameters.
#
#   MODE=distill METHOD=psc SEED=13 TRAIN_SECONDS=500 scripts/gpu_long_run.sh
#
# Locally between calls (docs/cohort.md "One run across jobs"): join the parts beside the sha256
# the call recorded for the whole archive, check it, and only then let it replace the old carry:
#   n=long_psc_seed13; mkdir -p .gpu/long/new && cat <files_at>/$n.tgz.part_* > .gpu/long/new/$n.tgz &&
#     cp <files_at>/$n.tgz.sha256 .gpu/long/new/ && python3 scripts/cohort.py seal --check .gpu/long/new/$n.tgz &&
#     mv .gpu/long/new/$n.tgz .gpu/long/new/$n.tgz.sha256 .gpu/long/ && rmdir .gpu/long/new
#   cat <files_at>/extras_*.tgz.part_* | tar xz -C SOMEWHERE   # logs, TensorBoard, eval
# The next call checks the carried archive again before it resumes (its sha256, that it opens, the
# run manifest, config and checkpoint: scripts/cohort.py open-carry) and refuses one that does not
# check, naming it (exit 2); a run dir whose checkpoint does not check is never packed.
# CARRY_DIR (.gpu/long) is where the carried archive is read from; RUNS (scratch) comes from
# scripts/gpu_env.sh: a LOCAL=1 rehearsal gets a new dir of its own unless RUNS is set.
set -euo pipefail
cd "$(dirname "$0")/.."
METHOD="${METHOD:-psc}" SEED="${SEED:-13}"
TRAIN_SECONDS="${TRAIN_SECONDS:-500}" EVAL="${EVAL:-0}" EVAL_SECONDS="${EVAL_SECONDS:-400}"
# Files come back up to 16 MiB each and 8 in all: parts of 15 MB keep a 17 MB checkpoint to two.
PART_SIZE="${PART_SIZE:-15m}"
MODE="${MODE:-train}" TEACHER="${TEACHER:-models/psc_anymal_d_fixed_task_seed13_it3000}"
# TAG names a variant of the same method and seed (an A/B of SETS), so each carries on separately.
case "$MODE" in
  train) default_config=configs/anymal_d_rough.toml name="long_${METHOD}_seed${SEED}${TAG:+_$TAG}" ;;
  distill) default_config=configs/distill.toml name="student_${METHOD}_seed${SEED}${TAG:+_$TAG}" ;;
  *) echo "MODE=$MODE: expected train or distill" >&2; exit 2 ;;
esac
[[ "${TAG:-}" =~ ^[A-Za-z0-9_-]*$ ]] || { echo "TAG=$TAG: letters, digits, '_' and '-' only (it names files)" >&2; exit 2; }
CONFIG="${CONFIG:-$default_config}"  # LOCAL=1 CONFIG=configs/quickstart.toml: a CPU dry run
extra=()  # SETS="k=v k=v": more overrides of a new run
for kv in ${SETS:-}; do extra+=(--set "$kv"); done
source scripts/gpu_env.sh  # OUT, RUNS, PSC, prefix; installs the carried wheels
exec > >(tee "$OUT/log_${name}.txt") 2>&1
EXTRA="$RUNS/extras_$name"  # what comes back beside the run archive, packed once at the end
rm -rf "$EXTRA" && mkdir -p "$EXTRA"
gpu_versions "$EXTRA/versions.txt"
RUN="$RUNS/$name"
carried="${CARRY_DIR:-.gpu/long}/$name.tgz"
cohort() { python3 scripts/cohort.py "$@"; }
iteration() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["iteration"])' "$1/manifest.json"; }

# What to resume: a warm machine's run dir (the call follows the last within its idle window) if
# it checks, the carried archive if it is further (or the run dir does not check). Each is checked
# before it is used: a truncated or damaged carry is refused here, before anything is trained.
warm=-1
if [ -f "$RUN/manifest.json" ]; then
  if cohort check-run "$RUN"; then warm=$(iteration "$RUN")
  else echo "=== this machine's $RUN does not check: not resumed"; fi
fi
if [ -f "$carried" ]; then
  rm -rf "$RUN.carried"
  cohort open-carry "$carried" "$RUN.carried" || { echo "=== $carried refused: nothing trained, nothing packed"; exit 2; }
  if [ "$(iteration "$RUN.carried")" -gt "$warm" ]; then
    [ -e "$RUN" ] && mv "$RUN" "$RUNS/aside_${name}_$(date +%s)"
    mv "$RUN.carried" "$RUN"
    echo "=== resuming $name from the carried run dir ($(du -sh "$carried" | cut -f1), sha256 checked)"
  else
    rm -rf "$RUN.carried"
    echo "=== resuming $name from the run dir this warm machine still holds (iteration $warm)"
  fi
elif [ -e "$RUN" ] && [ "$warm" -lt 0 ]; then
  echo "=== $RUN is there but does not check, and nothing is carried: refusing to start over it"; exit 2
fi

rc=0
finished() { grep -q '"finished": *true' "$RUN/manifest.json" 2>/dev/null; }
if finished; then
  echo "=== $name has finished: nothing to train" && : > "$RUNS/$name.log"
elif [ -f "$RUN/manifest.json" ]; then
  timeout --signal=TERM "$TRAIN_SECONDS" "$PSC" resume "$RUN" --venv "$prefix" > "$RUNS/$name.log" 2>&1 || rc=$?
else
  echo "=== starting $name"
  start=(train --config "$CONFIG")
  [ "$MODE" = distill ] && start=(distill --teacher "$TEACHER" --config "$CONFIG")
  timeout --signal=TERM "$TRAIN_SECONDS" "$PSC" "${start[@]}" --venv "$prefix" \
    --out "$RUN" --set seed="$SEED" --set curriculum.method="$METHOD" --set run.compact_checkpoints=true \
    --set run.checkpoint_every=100000 --set run.episode_log=false --set runtime.preallocate=false \
    --set runtime.cache_dir="$JAX_COMPILATION_CACHE_DIR" ${extra[@]+"${extra[@]}"} > "$RUNS/$name.log" 2>&1 || rc=$?
fi
tail -n 4 "$RUNS/$name.log"
cp "$RUNS/$name.log" "$EXTRA/train_${name}.log"
echo "=== psc exited $rc (124 = stopped at TRAIN_SECONDS by timeout; psc wrote its checkpoint first)"

# What travels back: config, manifest, metrics, log and the last checkpoint only.
last=$(python3 -c 'import json,sys; m=json.load(open(sys.argv[1])); print(m.get("last_checkpoint") or ""); print(m["iteration"], m["finished"])' "$RUN/manifest.json")
echo "=== manifest: $(echo "$last" | tail -n 1) (iteration finished)"
ckpt=$(echo "$last" | head -n 1)
it=$(echo "$last" | tail -n 1 | cut -d' ' -f1)
# The allocation log leaves the run dir once packed, so each call's extras hold only its own
# iterations, on a warm machine too (a carried run dir holds none; `psc resume` then starts a new
# log at the checkpoint, and a later resume continues it).
if [ -f "$RUN/allocation.jsonl" ]; then
  gzip -c "$RUN/allocation.jsonl" > "$EXTRA/allocation_upto_${it}.jsonl.gz" && rm "$RUN/allocation.jsonl"
fi
[ -d "$RUN/tb" ] && tar czf "$EXTRA/tb_upto_${it}.tgz" -C "$RUN" tb
keep=(config.resolved.toml manifest.json metrics.jsonl log.txt)
[ -d "$RUN/teacher" ] && keep+=(teacher)  # a student's copy of its teacher's parameters
[ -n "$ckpt" ] && keep+=("$ckpt")
# Never a good-looking archive of a broken run: it is checked (opens; the run dir in it has its
# config and a checkpoint whose every file has its recorded sha256) and its sha256 recorded in
# $name.tgz.sha256 (returned beside the parts) before it is returned.
rm -f "$RUNS/$name.tgz" "$RUNS/$name.tgz.sha256"
tar czf "$RUNS/$name.tgz" -C "$RUN" "${keep[@]}"
if ! cohort seal "$RUNS/$name.tgz"; then
  echo "=== the packed run does not check: nothing returned to carry on; the previous carry stays the one to resume"
  exit 1
fi
cp "$RUNS/$name.tgz.sha256" "$OUT/$name.tgz.sha256"
# Files come back only up to a size limit: the archive travels in PART_SIZE parts (cat them together).
split -b "$PART_SIZE" "$RUNS/$name.tgz" "$OUT/$name.tgz.part_"
echo "=== $name.tgz: $(du -sh "$RUNS/$name.tgz" | cut -f1) in $(ls "$OUT/$name.tgz.part_"* | wc -l) parts"

if [ "$EVAL" = 1 ] || { [ "$EVAL" != skip ] && finished; }; then
  echo "=== psc eval (six conditions) of $ckpt"
  erc=0
  timeout --signal=TERM "$EVAL_SECONDS" "$PSC" eval "$RUN" --venv "$prefix" > "$RUNS/${name}_eval.log" 2>&1 || erc=$?
  tail -n 12 "$RUNS/${name}_eval.log"
  echo "=== psc eval exited $erc"
  cp "$RUNS/${name}_eval.log" "$EXTRA/eval_${name}.log"
  [ -d "$RUN/eval" ] && cp -r "$RUN/eval" "$EXTRA/eval_${name}"
fi
if finished; then  # the finished run as a shipped model (parameters only, with its evaluation if any)
  rm -rf "$RUNS/model_$name"
  "$PSC" model "$RUN" --out "$RUNS/model_$name" --venv "$prefix" 2>&1 | tail -n 1 &&
    tar czf "$OUT/model_${name}_it${it}.tgz" -C "$RUNS" "model_$name" || echo "=== psc model failed"
fi
python3 - "$RUN/metrics.jsonl" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
keys = ["iteration", "steps_per_s", "episode/length", "episode/terrain_level", "episode/tracking", "cost/total", "ppo/lr", "distill/action_mse"]
for r in rows[:: max(1, len(rows) // 12)] + rows[-1:]:
    print("  ".join(f"{k}={r.get(k, float('nan')):.4g}" if isinstance(r.get(k), float) else f"{k}={r.get(k)}" for k in keys))
PY
tar czf "$RUNS/extras.tgz" -C "$EXTRA" .
split -b "$PART_SIZE" "$RUNS/extras.tgz" "$OUT/extras_${name}_upto_${it}.tgz.part_"
