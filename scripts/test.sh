#!/usr/bin/env bash
# Installs dependencies, builds (warnings are errors) and runs every test: the release build,
# then again under ASan + UBSan. Usage: scripts/test.sh [--quick]  (--quick: release only)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
jobs=$(nproc)
echo "== format check"
scripts/check-format.sh
echo "== release build"
cmake --preset release >/dev/null
cmake --build --preset release -j "$jobs"
ctest --preset release -j "$jobs"
if [[ "${1:-}" != "--quick" ]]; then
  echo "== asan + ubsan build"
  cmake --preset asan >/dev/null
  cmake --build --preset asan -j "$jobs"
  ctest --preset asan -j "$jobs"
fi
echo "== all tests passed"
