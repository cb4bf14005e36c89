#!/usr/bin/env bash
# Data-parallel training (docs/training.md): the same command alone and under mpirun, side by
# side in one run. Prints whether the .ptpm files are identical, the wall times and their ratio
# (target: 2 ranks >= 1.5x faster than 1 process), and the peak memory per rank (target: at most
# 0.6x of one process at 2 ranks). Also 3 ranks (oversubscribed on 2 cores: same bytes only).
#   bench/train_mpi.sh [BUILD_DIR] [-- extra train arguments]
set -euo pipefail
build=${1:-build/release}
shift || true
[[ "${1:-}" == "--" ]] && shift
args=(--synth 800 --seed 3 --trees 2 --depth 12 --threads 1)
(($#)) && args=("$@")
P=$build/palmtree
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
run() {  # name, launcher...
  local name=$1
  shift
  local t0 t1
  t0=$(date +%s.%N)
  "$@" "$P" train "${args[@]}" --out "$work/$name.ptpm" >"$work/$name.out" 2>"$work/$name.err"
  t1=$(date +%s.%N)
  local mem
  mem=$(grep -o 'peak memory per rank (MiB):[0-9 ]*' "$work/$name.err" | sed 's/.*://')
  echo "$name $(echo "$t1 - $t0" | bc) $mem" >>"$work/table"
}
run alone
run np2 mpirun --oversubscribe -np 2
run np3 mpirun --oversubscribe -np 3
echo "train ${args[*]}"
printf '%-6s %9s  %s\n' run "wall (s)" "peak MiB per rank"
while read -r name secs mem; do printf '%-6s %9.1f  %s\n' "$name" "$secs" "$mem"; done <"$work/table"
same() { cmp -s "$work/alone.ptpm" "$work/$1.ptpm" && echo identical || echo DIFFERENT; }
echo "bytes: 2 ranks vs alone $(same np2); 3 ranks vs alone $(same np3)"
read -r _ t1 m1 <<<"$(grep '^alone' "$work/table")"
read -r _ t2 m2a m2b <<<"$(grep '^np2' "$work/table")"
m2=$((m2a > m2b ? m2a : m2b))
echo "speed-up at 2 ranks: $(echo "scale=2; $t1 / $t2" | bc)x (target >= 1.5)"
echo "peak memory per rank at 2 ranks: $(echo "scale=2; $m2 / $m1" | bc)x of one process (target <= 0.6)"
