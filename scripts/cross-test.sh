#!/usr/bin/env bash
# Cross-builds palmtree for ARM with Debian's cross compilers and runs the tests under qemu-user.
#   scripts/cross-test.sh [aarch64|armhf|all]      (default: all)
# aarch64: the runtime, the palmtree CLI and the tests (AARCH64_TESTS, default all: every area
#          but the host data tools' renderer and eval), run under qemu-aarch64 (plus a CLI
#          smoke run: palmtree run on the synthetic source).
# armhf:   the runtime and the test areas in ARMHF_TESTS (default core: the tests that link the
#          runtime alone, tests/CMakeLists.txt), run under qemu-arm, plus the packaging
#          test (install, then a consumer linked against the installed runtime, run under qemu).
# Environment: CROSS_BUILD_ROOT (default build/cross), JOBS (default nproc).
#
# Target libpng/zlib: never installed as :arm64/:armhf packages (multiarch would upgrade the
# host libc). Their .debs are fetched with apt-get into a private apt state (the host's apt and
# dpkg configuration are not touched) and unpacked with dpkg -x into a sysroot under the build
# root; the static libraries are linked. Eigen, Catch2, CLI11 and nlohmann_json headers are
# architecture independent and come from the host.
set -euo pipefail
cd "$(dirname "$0")/.."
which=${1:-all}
root=$(realpath -m "${CROSS_BUILD_ROOT:-build/cross}")
jobs=${JOBS:-$(nproc)}
# Test areas (tests/<area>) cross-built and run (set to "" for the runtime and the packaging
# test only, which need neither train/ nor platform/).
# "all": every target and every test (the tests start the CLI through qemu, see
# tests/CMakeLists.txt). Otherwise a list of areas, whose tests that start the CLI are skipped.
AARCH64_TESTS=${AARCH64_TESTS-all}
ARMHF_TESTS=${ARMHF_TESTS-core}
SPAWNING_TESTS="cli: |palmtree (record|show|synth)|train-normals writes"
# AARCH64_CLI=0 skips the CLI. FIRMWARE_MODEL_DIR=<host build>/examples/firmware_model also
# builds examples/firmware for the target and prints its size.
AARCH64_CLI=${AARCH64_CLI-1}
FIRMWARE_MODEL_DIR=${FIRMWARE_MODEL_DIR-}

SUDO=""
[[ $(id -u) -ne 0 ]] && SUDO=sudo
need=()
case "$which" in
  aarch64) need+=(g++-aarch64-linux-gnu) ;;
  armhf) need+=(g++-arm-linux-gnueabihf) ;;
  all) need+=(g++-aarch64-linux-gnu g++-arm-linux-gnueabihf) ;;
  *) echo "usage: $0 [aarch64|armhf|all]" >&2; exit 2 ;;
esac
need+=(qemu-user cmake ninja-build dpkg-dev)
missing=()
for p in "${need[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# sysroot DEBARCH TRIPLE -> prints the sysroot path (libpng + zlib headers and static libs).
sysroot() {
  local arch=$1 triple=$2
  local dir=$root/sysroot-$arch apt=$root/apt-$arch
  if [[ -f $dir/usr/lib/$triple/libpng16.a && -f $dir/usr/lib/$triple/libz.a ]]; then
    echo "$dir"
    return
  fi
  mkdir -p "$apt/state/lists/partial" "$apt/cache/archives/partial" "$apt/debs" "$dir"
  : >"$apt/state/status"
  local opts=(-q -o "Dir::State=$apt/state" -o "Dir::State::status=$apt/state/status"
              -o "Dir::Cache=$apt/cache" -o "APT::Architecture=$arch"
              -o "APT::Architectures::=$arch" -o "APT::Sandbox::User=root")
  apt-get "${opts[@]}" update >&2
  (cd "$apt/debs" && apt-get "${opts[@]}" download libpng-dev zlib1g-dev >&2)
  for d in "$apt"/debs/*.deb; do dpkg -x "$d" "$dir"; done
  if [[ ! -f $dir/usr/lib/$triple/libpng16.a || ! -f $dir/usr/lib/$triple/libz.a ]]; then
    echo "cross-test: could not make the $arch sysroot (libpng-dev, zlib1g-dev)" >&2
    exit 1
  fi
  echo "$dir"
}

# cross ARCH DEBARCH TRIPLE TOOLCHAIN "AREAS" EXTRA_TARGETS...
cross() {
  local name=$1 arch=$2 triple=$3 tc=$4 areas=$5
  shift 5
  local t0=$SECONDS
  local sr
  sr=$(sysroot "$arch" "$triple") || exit 1
  local b=$root/$name
  # With every test: but the renderer and eval areas (the host's synthetic-data and metrics
  # tools, 75 s of tests under qemu), not built for the target. The renderer's code still runs
  # here inside the pipeline, estimator and run tests, which render their frames.
  local skip=""
  [[ $areas == all ]] && skip="renderer;eval"
  echo "== $name: configure ($b, sysroot $sr)"
  cmake -S . -B "$b" -G Ninja -DCMAKE_BUILD_TYPE=Release -DPALMTREE_SKIP_TEST_AREAS="$skip" \
    -DCMAKE_TOOLCHAIN_FILE="$PWD/$tc" -DPALMTREE_CROSS_SYSROOT="$sr" \
    -DPALMTREE_BUILD_BENCH=OFF -DPALMTREE_TEST_COMPILE_OPTIONS=-O1 \
    -DPALMTREE_HOST_COMPILE_OPTIONS=-O1 \
    -DPNG_LIBRARY="$sr/usr/lib/$triple/libpng16.a" -DPNG_PNG_INCLUDE_DIR="$sr/usr/include" \
    -DZLIB_LIBRARY="$sr/usr/lib/$triple/libz.a" -DZLIB_INCLUDE_DIR="$sr/usr/include" \
    ${FIRMWARE_MODEL_DIR:+-DPALMTREE_FIRMWARE_MODEL_DIR="$(realpath "$FIRMWARE_MODEL_DIR")"} \
    >/dev/null
  local targets=(palmtree_runtime "$@")
  [[ -n $FIRMWARE_MODEL_DIR ]] && targets+=(palmtree_firmware)
  local regex="^packaging:"
  local exclude="$SPAWNING_TESTS"
  if [[ $areas == all ]]; then
    # Every target (benchmarks are off) and every test but the v4l2 area's end-to-end ones
    # ("v4l2 e2e:", "v4l2 run:"), which preload a fake camera library into a program (not done
    # under qemu-user; the in-process fake-device tests run), and five host-side
    # training tests (forest, normal-tree and pose-model learning and their accuracy; training
    # is a host tool) that take 15-60 s each under qemu and test no architecture-dependent code
    # the others do not (the pipeline's own bits on aarch64: the crossarch reference test). They
    # all run natively and under the sanitizers.
    targets=(all)
    regex="."
    exclude="^v4l2: ?v4l2 (e2e|run):|^fcrf:a forest beats the constant-mean baseline|^normal_tree:tree trained on analytic scenes"
    exclude+="|^pipeline:pipeline: a tiny trained model beats the mean pose|^normal_tree:training is deterministic"
    exclude+="|^fcrf:mixed forests split on both kinds"
  else
    for a in $areas; do
      targets+=("test_$a")
      regex+="|^$a:"
    done
  fi
  echo "== $name: build ${targets[*]} (-j $jobs)"
  cmake --build "$b" -j "$jobs" --target "${targets[@]}"
  echo "== $name: build done after $((SECONDS - t0)) s; ctest under qemu: $areas"
  ctest --test-dir "$b" -j "$jobs" -R "$regex" -E "$exclude" --output-on-failure \
    --timeout 900
  if [[ -n $FIRMWARE_MODEL_DIR ]]; then
    echo "== $name: palmtree_firmware size (bytes; the model array is in .rodata, counted in text)"
    "$triple-size" "$b/examples/palmtree_firmware"
  fi
  echo "== $name: done in $((SECONDS - t0)) s"
}

if [[ $which == aarch64 || $which == all ]]; then
  cli=()
  [[ $AARCH64_CLI == 1 ]] && cli=(palmtree)
  cross aarch64 arm64 aarch64-linux-gnu toolchains/aarch64-linux-gnu.cmake "$AARCH64_TESTS" "${cli[@]}"
  if [[ $AARCH64_CLI == 1 ]]; then
    echo "== aarch64: palmtree run on the synthetic source under qemu-aarch64"
    qemu-aarch64 -L /usr/aarch64-linux-gnu "$root/aarch64/palmtree" run \
      --source "synth?speed=fast&seed=3" --frames 5 --json --quiet >"$root/aarch64/run-synth.jsonl"
    test "$(wc -l <"$root/aarch64/run-synth.jsonl")" -eq 5
    echo "   5 JSON lines: ok ($root/aarch64/run-synth.jsonl)"
  fi
fi
if [[ $which == armhf || $which == all ]]; then
  cross armhf armhf arm-linux-gnueabihf toolchains/arm-linux-gnueabihf.cmake "$ARMHF_TESTS"
fi
echo "== cross tests passed ($which) in $SECONDS s"
