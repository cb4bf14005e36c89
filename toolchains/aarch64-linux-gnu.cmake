# Cross build for 64-bit ARM Linux with Debian's cross compiler (apt-get install
# g++-aarch64-linux-gnu qemu-user; never :arm64 packages, see docs/device.md):
#   cmake -S . -B build/aarch64 -G Ninja -DCMAKE_TOOLCHAIN_FILE=toolchains/aarch64-linux-gnu.cmake \
#         -DPALMTREE_CROSS_SYSROOT=/path/with/arm64/libpng   (scripts/cross-test.sh makes one)
# NEON (Advanced SIMD) is part of ARMv8-A: always on (simd.h's NEON backend, Eigen). ctest runs
# the tests through qemu-aarch64.
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(PALMTREE_CROSS_TRIPLE aarch64-linux-gnu)
set(PALMTREE_QEMU qemu-aarch64)
include(${CMAKE_CURRENT_LIST_DIR}/debian-cross.cmake)
