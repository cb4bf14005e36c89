#!/usr/bin/env bash
# Installs dependencies, builds (warnings are errors) and runs every test:
#   1. clang-format check;
#   2. the release build and its tests;
#   3. the same under ASan + UBSan;
#   4. cross builds: aarch64 (runtime, CLI and every test, run under qemu-aarch64) and armhf
#      (the runtime's tests under qemu-arm), scripts/cross-test.sh;
#   5. the libFuzzer targets (.ptm and .ptn loaders, frame readers, .ptrec reader) for a
#      bounded time each, scripts/fuzz.sh (FUZZ_SECONDS per target, default 5: CI's 30 minutes
#      are nearly spent).
# Usage: scripts/test.sh [--quick]   (--quick: steps 1 and 2 only)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
jobs=$(nproc)
t0=$SECONDS
step() { echo "== $1 (at $((SECONDS - t0)) s)"; }
step "format check"
scripts/check-format.sh
step "release build"
cmake --preset release >/dev/null
cmake --build --preset release -j "$jobs"
ctest --preset release -j "$jobs"
if [[ "${1:-}" != "--quick" ]]; then
  step "asan + ubsan build"
  cmake --preset asan >/dev/null
  cmake --build --preset asan -j "$jobs"
  ctest --preset asan -j "$jobs"
  step "cross builds (aarch64, armhf) under qemu"
  scripts/cross-test.sh all
  step "fuzzing, ${FUZZ_SECONDS:-5} s per target"
  scripts/fuzz.sh "${FUZZ_SECONDS:-5}"
fi
echo "== all tests passed in $((SECONDS - t0)) s"
