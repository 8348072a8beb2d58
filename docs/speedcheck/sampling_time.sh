#!/bin/bash
# Sampling time of `effgrasp-sample object=can.obj n=16` (README, "Sampling time"), each
# setting in a fresh process. Run it with no other job on the machine, from the
# repository root: `bash docs/speedcheck/sampling_time.sh`. With OLD=/path/to/worktree
# (e.g. `git worktree add /tmp/old a3c39bb`) every setting also runs on that tree,
# alternated with this one. Outputs and logs go to logs/speedcheck/sampling_<time>/.
set -u
REPO=$(pwd)
OUT=$REPO/logs/speedcheck/sampling_$(date +%H%M%S)
mkdir -p "$OUT"
CAN=$REPO/logs/speedcheck/can.obj
[ -f "$CAN" ] || "$REPO/.venv/bin/python" -c "
import trimesh; trimesh.creation.cylinder(radius=0.033, height=0.12, sections=64).export('$CAN')"
TREES="new ${OLD:+old}"
run() {  # tree name overrides...
  local tree=$1 name=$2; shift 2
  local dir=$REPO path=
  if [ "$tree" = old ]; then dir=$OLD; path=$OLD/src; fi
  (cd "$dir" && PYTHONPATH=$path "$REPO/.venv/bin/effgrasp-sample" object="$CAN" n=16 "$@" \
     out="$OUT/${tree}_$name.pt" > "$OUT/${tree}_$name.log" 2>&1)
  echo "$tree $name: $(grep 'time per grasp' "$OUT/${tree}_$name.log")" | tee -a "$OUT/summary.txt"
}
echo "load before: $(cat /proc/loadavg)" | tee "$OUT/summary.txt"
for tree in $TREES; do  # compile or load numba's caches, untimed
  run $tree warm guidance=eff nfe=2 energy=original n_surface_points=2048
done
DDPM="ckpt_path=checkpoints/synthetic_small_ddpm.ckpt guidance=gradient energy=original n_surface_points=2048"
for round in ${ROUNDS:-1 2 3}; do
  for tree in $TREES; do
    for nfe in 10 20 100; do
      run $tree eff_p512_nfe$nfe guidance=eff nfe=$nfe
      run $tree eff_p2048_nfe$nfe guidance=eff nfe=$nfe n_surface_points=2048
    done
    run $tree ddpm_grad_nfe20 $DDPM nfe=20
    run $tree ddpm_grad_nfe100 $DDPM nfe=100
    run $tree none_nfe20 guidance=none nfe=20
  done
done
for tree in $TREES; do  # ablation line f: seconds per grasp before the compiled search
  run $tree line_f_nfe20 guidance=eff energy=original nfe=20 n_surface_points=2048
done
echo "load after: $(cat /proc/loadavg)" | tee -a "$OUT/summary.txt"
