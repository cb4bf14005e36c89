# Cross build for 32-bit ARM Linux, hard float (Debian armhf) with Debian's cross compiler
# (apt-get install g++-arm-linux-gnueabihf qemu-user; never :armhf packages):
#   cmake -S . -B build/armhf -G Ninja -DCMAKE_TOOLCHAIN_FILE=toolchains/arm-linux-gnueabihf.cmake \
#         -DPALMTREE_CROSS_SYSROOT=/path/with/armhf/libpng
# NEON on: -mfpu=neon -mfloat-abi=hard (Debian's armhf default is VFPv3-D16 without NEON).
# armv7 NEON has no vector division or square root (simd.h does those lane by lane on the VFP).
# ctest runs the tests through qemu-arm.
set(CMAKE_SYSTEM_PROCESSOR armv7l)
set(PALMTREE_CROSS_TRIPLE arm-linux-gnueabihf)
set(PALMTREE_QEMU qemu-arm)
set(CMAKE_C_FLAGS_INIT "-march=armv7-a -mfpu=neon -mfloat-abi=hard")
set(CMAKE_CXX_FLAGS_INIT "-march=armv7-a -mfpu=neon -mfloat-abi=hard")
include(${CMAKE_CURRENT_LIST_DIR}/debian-cross.cmake)
