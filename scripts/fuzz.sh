#!/usr/bin/env bash
# Builds the libFuzzer targets (tests/fuzz) with clang, ASan and UBSan in their own build
# directory and runs each for a bounded time on a copy of its corpus (tests/fuzz/corpus/<target>;
# new inputs stay in the build directory, the committed corpus is not modified).
#   scripts/fuzz.sh [SECONDS_PER_TARGET]     default 60 (4 targets: about 4 minutes of fuzzing)
# Environment: PALMTREE_FUZZ_BUILD (default build/fuzz), PALMTREE_FUZZ_JOBS (default 2).
# Exit status: non-zero when a target finds a crash, leak, sanitizer error or timeout (the
# reproducer is left in the build directory, named crash-*/leak-*/timeout-*).
set -euo pipefail
cd "$(dirname "$0")/.."
seconds="${1:-60}"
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
targets=(fuzz_model fuzz_normal_tree fuzz_frame fuzz_recording)
cmake --build "$build" -j "$jobs" --target "${targets[@]}"
status=0
for t in "${targets[@]}"; do
  work="$build/fuzz-corpus/$t"
  mkdir -p "$work"
  cp -n tests/fuzz/corpus/"$t"/* "$work"/ 2>/dev/null || true
  echo "== $t: ${seconds}s"
  if ! (cd "$build" && ./tests/fuzz/"$t" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 \
        -max_len=65536 -print_final_stats=1 "fuzz-corpus/$t" 2>&1 | tail -n 25); then
    status=1
  fi
done
ls "$build"/crash-* "$build"/leak-* "$build"/timeout-* 2>/dev/null && status=1
exit "$status"
