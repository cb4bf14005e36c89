#!/usr/bin/env bash
# Calibration runs of the training cost model (docs/training.md, "Cost model"): the benchmark's
# command alone, on 2 ranks and on 4 (oversubscribed), then bench/train_cost_model.py on their
# figures (wall time, rank 0's time in collectives, its calls and bytes).
#   bench/train_calibrate.sh [BUILD_DIR]
set -euo pipefail
build=${1:-build/release}
P=$build/palmtree
args=(--synth 800 --seed 3 --trees 2 --depth 12 --threads 1)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
declare -A wall coll calls mib
for R in 1 2 4; do
  launch=()
  ((R > 1)) && launch=(mpirun --oversubscribe -np "$R")
  t0=$(date +%s.%N)
  "${launch[@]}" "$P" train "${args[@]}" --out "$work/c$R.ptpm" >"$work/c$R.out" 2>"$work/c$R.err"
  t1=$(date +%s.%N)
  wall[$R]=$(echo "$t1 - $t0" | bc)
  line=$(grep "rank 0's collectives" "$work/c$R.err" || true)
  coll[$R]=$(sed -n 's/.*MiB, \([0-9.]*\) s in them.*/\1/p' <<<"$line")
  calls[$R]=$(awk '{print $5 + $10}' <<<"$line")
  mib[$R]=$(awk '{print $8 + $13}' <<<"$line")
  echo "$R ranks: ${wall[$R]} s; ${line:-no collectives}"
done
cmp -s "$work/c1.ptpm" "$work/c2.ptpm" && cmp -s "$work/c1.ptpm" "$work/c4.ptpm" &&
  echo "models: identical" || echo "models: DIFFERENT"
cmd=(python3 "$(dirname "$0")/train_cost_model.py" "${wall[1]}" "${wall[2]}" "${wall[4]}"
     "${coll[2]}" "${coll[4]}" "${calls[2]}" "${mib[2]}" "${mib[4]}")
echo "${cmd[*]}"
"${cmd[@]}"
