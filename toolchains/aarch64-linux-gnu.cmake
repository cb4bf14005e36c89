# Cross build for 64-bit ARM Linux with Debian's cross compiler (apt-get install
# g++-aarch64-linux-gnu qemu-user; never :arm64 packages, see docs/device.md):
#   cmake -S . -B build/aarch64 -G Ninja -DCMAKE_TOOLCHAIN_FILE=toolchains/aarch64-linux-gnu.cmake \
#         -DPALMTREE_CROSS_SYSROOT=/path/with/arm64/libpng   (scripts/cross-test.sh makes one)
# NEON (Advanced SIMD) is part of ARMv8-A: always on, Eigen vectorises with it. ctest runs the
# tests through qemu-aarch64 (CMAKE_CROSSCOMPILING_EMULATOR).
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(PALMTREE_CROSS_TRIPLE aarch64-linux-gnu)
set(CMAKE_C_COMPILER ${PALMTREE_CROSS_TRIPLE}-gcc)
set(CMAKE_CXX_COMPILER ${PALMTREE_CROSS_TRIPLE}-g++)

# Target libraries: the cross compiler's own root, then an optional private sysroot with the
# target's libpng/zlib (unpacked .debs), then the host root for architecture-independent
# packages only (Eigen, Catch2, CLI11, nlohmann_json headers and CMake configs; host libraries
# live in /usr/lib/x86_64-linux-gnu, which a target search never looks at).
set(PALMTREE_CROSS_SYSROOT "" CACHE PATH "Extra root holding target libraries (libpng, zlib)")
set(CMAKE_FIND_ROOT_PATH /usr/${PALMTREE_CROSS_TRIPLE} ${PALMTREE_CROSS_SYSROOT} /)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
set(CMAKE_LIBRARY_ARCHITECTURE ${PALMTREE_CROSS_TRIPLE})
# pkg-config must not hand out the host's .pc files.
set(ENV{PKG_CONFIG_LIBDIR} "${PALMTREE_CROSS_SYSROOT}/usr/lib/${PALMTREE_CROSS_TRIPLE}/pkgconfig")

set(CMAKE_CROSSCOMPILING_EMULATOR qemu-aarch64;-L;/usr/${PALMTREE_CROSS_TRIPLE})
