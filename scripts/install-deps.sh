#!/usr/bin/env bash
# Installs everything palmtree needs on Debian 12, as root. Idempotent.
#   scripts/install-deps.sh          build + test dependencies (native, sanitizers, ARM, fuzzing)
#   scripts/install-deps.sh --peers  also the benchmark-only peers (PCL, OpenCV)
set -euo pipefail
pkgs=(build-essential cmake ninja-build pkg-config git clang-format
      libeigen3-dev libflatbuffers-dev flatbuffers-compiler catch2
      libpng-dev libcli11-dev nlohmann-json3-dev libcamera-dev libmatio-dev
      libopenmpi-dev openmpi-bin
      clang libclang-rt-14-dev
      g++-aarch64-linux-gnu g++-arm-linux-gnueabihf qemu-user dpkg-dev)
# libcamera-dev: the libcamera source (platform/); libmatio-dev: NYU's joint_data.mat (train/,
# host builds only; without it that reader is compiled out); libopenmpi-dev + openmpi-bin: the
# data-parallel trainer (train/, host builds only: PALMTREE_MPI); clang + libclang-rt: the libFuzzer
# targets (scripts/fuzz.sh); the cross compilers and qemu-user: the ARM builds (scripts/cross-test.sh;
# their target libpng/zlib are unpacked into a private sysroot, never installed as :arm64).
if [[ "${1:-}" == "--peers" ]]; then
  pkgs+=(libpcl-dev libopencv-dev libopencv-contrib-dev)
fi
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  SUDO=""
  [[ $(id -u) -ne 0 ]] && SUDO=sudo
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
