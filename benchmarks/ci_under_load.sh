#!/usr/bin/env bash
# The suite as CI runs it (`make test`), with two busy-loop processes beside it: on a 2-core
# machine the tests get about half of it, which is what a shared CI machine gives them. The
# suite must stay green that way (its tests wait on events with generous deadlines; wall-time
# ratios are benchmarks). Prints each run's outcome and wall time; exits 1 if any run failed.
#
#   benchmarks/ci_under_load.sh [RUNS]        (default 1; the acceptance is 3 in a row)
#   BUSY=0 benchmarks/ci_under_load.sh        (the same on an idle machine, for comparison)
set -uo pipefail
cd "$(dirname "$0")/.."
runs="${1:-1}"
busy="${BUSY:-2}"
pids=()
stop_busy() { for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done; }
trap stop_busy EXIT
for _ in $(seq 1 "$busy"); do
  (while :; do :; done) &
  pids+=("$!")
done
echo "ci_under_load: $busy busy loops (pids ${pids[*]:-none}) beside $runs run(s) of make test on $(nproc) cores"
failed=0
results=()
for i in $(seq 1 "$runs"); do
  start=$(date +%s)
  make test
  code=$?
  took=$(( $(date +%s) - start ))
  [ "$code" -eq 0 ] || failed=1
  results+=("run $i: exit $code, ${took} s")
done
printf '%s\n' "${results[@]}"
exit "$failed"
