#!/usr/bin/env bash
# Builds the libFuzzer targets (tests/fuzz) with clang, ASan and UBSan in their own build
# directory and runs each for a bounded time on a copy of its corpus (tests/fuzz/corpus/<target>,
# a *_run target sharing its parse target's; new inputs stay in the build directory, the
# committed corpus is not modified).
#   scripts/fuzz.sh [SECONDS_PER_TARGET]     default 60 (6 targets: about 6 minutes of fuzzing)
#   scripts/fuzz.sh --runs PARSE_RUNS RUN_RUNS [TARGET...]
#       a campaign: each parse target for PARSE_RUNS executions, each *_run target for RUN_RUNS,
#       as PALMTREE_FUZZ_JOBS parallel jobs (libFuzzer -jobs; the runs are split between them).
#       Logs: build/fuzz/campaign/<target>.log (the job logs fuzz-<n>.log alongside).
# Environment: PALMTREE_FUZZ_BUILD (default build/fuzz), PALMTREE_FUZZ_JOBS (default 2).
# Exit status: non-zero when a target finds a crash, leak, sanitizer error or timeout (the
# reproducer is left in the build directory, named crash-*/leak-*/timeout-*).
set -euo pipefail
cd "$(dirname "$0")/.."
campaign=0
if [[ "${1:-}" == "--runs" ]]; then
  campaign=1
  parse_runs="$2"
  run_runs="$3"
  shift 3
else
  seconds="${1:-60}"
  shift || true
fi
build="${PALMTREE_FUZZ_BUILD:-build/fuzz}"
jobs="${PALMTREE_FUZZ_JOBS:-2}"
san="-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer"
# -O1 with line tables: RelWithDebInfo's -O2 -g would compile about twice as long for a few
# seconds of fuzzing (stack traces keep their file:line).
cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DCMAKE_C_FLAGS_RELWITHDEBINFO="-O1 -gline-tables-only -DNDEBUG" \
  -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -gline-tables-only -DNDEBUG" \
  -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++ \
  -DCMAKE_C_FLAGS="-fsanitize=fuzzer-no-link $san" \
  -DCMAKE_CXX_FLAGS="-fsanitize=fuzzer-no-link $san" \
  -DCMAKE_EXE_LINKER_FLAGS="$san" \
  -DPALMTREE_FUZZ=ON -DPALMTREE_WERROR=OFF -DPALMTREE_BUILD_BENCH=OFF >/dev/null
targets=(fuzz_model fuzz_model_run fuzz_normal_tree fuzz_normal_tree_run fuzz_frame fuzz_recording)
if [[ $# -gt 0 ]]; then targets=("$@"); fi
cmake --build "$build" -j "$jobs" --target "${targets[@]}"
status=0
for t in "${targets[@]}"; do
  corpus="${t%_run}"
  work="$build/fuzz-corpus/$corpus"
  mkdir -p "$work"
  cp -n tests/fuzz/corpus/"$corpus"/* "$work"/ 2>/dev/null || true
  common=(-timeout=10 -rss_limit_mb=2048 -max_len=65536 -print_final_stats=1)
  if [[ $campaign == 1 ]]; then
    runs="$parse_runs"
    [[ "$t" == *_run ]] && runs="$run_runs"
    log="campaign/$t"
    mkdir -p "$build/$log"
    echo "== $t: $runs runs in $jobs jobs ($build/$log)"
    # -jobs=N runs N fuzzing processes of runs/N executions each (workers = jobs).
    if ! (cd "$build/$log" && ../../tests/fuzz/"$t" -jobs="$jobs" -workers="$jobs" \
          -runs=$((runs / jobs)) "${common[@]}" "../../fuzz-corpus/$corpus" >/dev/null 2>&1); then
      status=1
    fi
    for f in "$build/$log"/fuzz-*.log; do
      grep -E "stat::number_of_executed_units|ERROR|SUMMARY|Done" "$f" | sed "s|^|$(basename "$f"): |"
    done
  else
    echo "== $t: ${seconds}s"
    if ! (cd "$build" && ./tests/fuzz/"$t" -max_total_time="$seconds" "${common[@]}" \
          "fuzz-corpus/$corpus" 2>&1 | tail -n 25); then
      status=1
    fi
  fi
done
# Any reproducer left behind fails the run (each pattern on its own: ls of several patterns
# exits non-zero when one of them matches nothing, even if another matched).
for f in "$build"/crash-* "$build"/leak-* "$build"/timeout-* "$build"/campaign/*/crash-* \
  "$build"/campaign/*/leak-* "$build"/campaign/*/timeout-*; do
  if [[ -e "$f" ]]; then
    echo "fuzz: reproducer $f"
    status=1
  fi
done
exit "$status"
