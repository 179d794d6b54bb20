#!/usr/bin/env bash
# The comparison cohort (issue 28), one short GPU job at a time, on machines that keep nothing.
#
# One call = one job: resume the run in progress (carried in .gpu/cohort/active/), start the next
# unfinished run of the cohort's order when it ends, evaluate finished runs on the spec's grid,
# and, before DEADLINE seconds, return in $OUT exactly what the next job needs (scripts/cohort.py
# has the details; docs/cohort.md the walk-through):
#   cohort_status.json                              written last: what ran, what is carried on
#   cohort_active_<label>__seed_<s>.tgz.part_*      the run in progress (compact checkpoint, 15 MB parts)
#   cohort_done_<label>__seed_<s>.tgz               each run finished in this job (psc model + curves)
#   cohort_log.txt                                  the psc sweep output of every leg
#
#   DEADLINE=540 bash scripts/gpu_cohort.sh                      carry: [".whl", ".gpu"], timeout_s 600
#   SPEC=sweeps/comparison.toml DEADLINE=540 bash scripts/gpu_cohort.sh
#
# Then, on the development machine (finished runs → results/<name>/, the run in progress → .gpu/cohort/):
#   python3 scripts/cohort.py unpack <files_at>
#
# LOCAL=1 SETS="run.iterations=6 env.num_envs=…" SPEC=… rehearses it on CPU (tests/test_cohort_driver.py).
# Knobs (seconds): DEADLINE (540, counted from this script's start), PACK_SECONDS (30, kept for
# packing), GRACE (15: SIGTERM goes out PACK_SECONDS + GRACE before the deadline, SIGKILL GRACE
# later), MIN_LEG (150, the shortest training leg worth starting: compilation is ~45 s of it),
# EVAL_SECONDS (260, a paper-grid eval on an H100/H200). SETS: extra `psc sweep --set`s, the same
# every job (they are part of each run's config).
set -euo pipefail
export COHORT_T0="${COHORT_T0:-$(date +%s.%N)}"  # DEADLINE counts from here (wheel install included)
cd "$(dirname "$0")/.."
SPEC="${SPEC:-sweeps/comparison.toml}"
source scripts/gpu_env.sh  # OUT, RUNS, PSC, prefix; installs the carried wheels
export OUT RUNS PSC prefix
gpu_versions "$OUT/cohort_log.txt" > /dev/null  # the log starts with the card and versions
exec python3 scripts/cohort.py drive --spec "$SPEC" "$@"
