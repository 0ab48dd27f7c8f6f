#!/usr/bin/env bash
# The suite as CI runs it (`make test`), with other work beside it: on a 2-core machine the
# tests get about half of it, which is what a shared CI machine gives them. The suite must
# stay green that way (its tests wait on events with generous deadlines; wall-time ratios
# are benchmarks) and must not be answered by processes it did not start (every ROS domain
# comes from the run's pool, test/ros_domains.py). Prints each run's outcome and wall time;
# exits 1 if any run failed.
#
#   benchmarks/ci_under_load.sh [RUNS]        two busy loops beside RUNS runs in a row
#                                             (default 1; the acceptance is 3 in a row)
#   BUSY=0 benchmarks/ci_under_load.sh        the same on an idle machine, for comparison
#   BESIDE=demo benchmarks/ci_under_load.sh   `density-planner demo` looping beside it
#   BESIDE=suite benchmarks/ci_under_load.sh  a second suite at the same time, from a clone
#                                             of this checkout's HEAD (its own .venv)
set -uo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
runs="${1:-1}"
beside="${BESIDE:-busy}"
busy="${BUSY:-2}"
pids=()
stop_beside() {
  # each job beside runs in a session of its own: stop the whole of it (a demo stops its
  # nodes on SIGTERM)
  for p in "${pids[@]}"; do kill -TERM -- "-$p" 2>/dev/null; done
  for p in "${pids[@]}"; do while kill -0 "$p" 2>/dev/null; do sleep 1; done; done
}
trap stop_beside EXIT
case "$beside" in
  busy)
    for _ in $(seq 1 "$busy"); do
      setsid bash -c 'while :; do :; done' &
      pids+=("$!")
    done
    what="$busy busy loop(s)" ;;
  demo)
    : > /tmp/ci_beside_demos.txt
    setsid bash -c 'n=0; while :; do n=$((n + 1));
        .venv/bin/density-planner demo --quiet --bag none --png /tmp/ci_beside_demo.png \
          > /tmp/ci_beside_demo.log 2>&1; echo "demo $n: exit $?" >> /tmp/ci_beside_demos.txt;
      done' &
    pids+=("$!")
    what="a density-planner demo in a loop (outcomes in /tmp/ci_beside_demos.txt)" ;;
  suite)
    second="$(mktemp -d /tmp/ci_second_suite.XXXXXX)"
    git clone -q . "$second/clone"
    setsid bash -c "cd '$second/clone' && make test > '$second/suite.log' 2>&1;
                    echo \"second suite: exit \$?\" >> '$second/suite.log'" &
    pids+=("$!")
    what="a second suite (log in $second/suite.log)" ;;
  *) echo "BESIDE must be busy, demo or suite" >&2; exit 2 ;;
esac
echo "ci_under_load: $what beside $runs run(s) of make test on $(nproc) cores"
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
if [ "$beside" = suite ]; then             # its outcome counts too: wait for it
  while kill -0 "${pids[0]}" 2>/dev/null; do sleep 5; done
  tail -n 3 "$second/suite.log"
  grep -q "second suite: exit 0" "$second/suite.log" || failed=1
fi
[ "$beside" = demo ] && cat /tmp/ci_beside_demos.txt
printf '%s\n' "${results[@]}"
exit "$failed"
