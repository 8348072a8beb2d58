#!/bin/bash
# Evaluator throughput A/B (docs/sim_validation.md, "Throughput"): the simulation
# benchmark's 200 grasps on 2 workers, this tree and OLD alternated ROUNDS times, so
# that load drift hits both alike. Run it with no other job on the machine, from the
# repository root: `OLD=/path/to/worktree bash docs/speedcheck/sim_ab.sh` (e.g.
# `git worktree add /tmp/old 79229e8`); without OLD only this tree runs. Outputs go to
# logs/speedcheck/sim_ab_<time>/. (Re-written 2026-12-18: the script the doc's figures
# came from lived in the git-ignored logs/ and was lost; this one runs the same command.)
set -u
REPO=$(pwd)
OUT=$REPO/logs/speedcheck/sim_ab_$(date +%H%M%S)
mkdir -p "$OUT"
TREES="new ${OLD:+old}"
run() {  # tree round
  local tree=$1 round=$2 dir=$REPO path=
  if [ "$tree" = old ]; then dir=$OLD; path=$OLD/src; fi
  (cd "$dir" && PYTHONPATH=$path "$REPO/.venv/bin/python" -m effgrasp.benchmarks.sim bench --n 200 \
     --workers 2 --engines "${ENGINES:-pybullet}" > "$OUT/${tree}_$round.json" 2> "$OUT/${tree}_$round.log")
  echo "$tree round $round: $("$REPO/.venv/bin/python" -c "
import json, sys; d = json.load(open(sys.argv[1]))
print(f\"{d['grasps_per_second']:.1f} grasps/s, {d['cpu_seconds_per_grasp']:.3f} CPU s per grasp, Suc.6 {d['suc6']:.1f} %\")
" "$OUT/${tree}_$round.json")" | tee -a "$OUT/summary.txt"
}
echo "load before: $(cat /proc/loadavg)" | tee "$OUT/summary.txt"
for round in ${ROUNDS:-1 2}; do
  for tree in $TREES; do run $tree $round; done
done
echo "load after: $(cat /proc/loadavg)" | tee -a "$OUT/summary.txt"
