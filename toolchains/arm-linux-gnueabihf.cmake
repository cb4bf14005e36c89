# Cross build for 32-bit ARM Linux, hard float (Debian armhf) with Debian's cross compiler
# (apt-get install g++-arm-linux-gnueabihf qemu-user; never :armhf packages):
#   cmake -S . -B build/armhf -G Ninja -DCMAKE_TOOLCHAIN_FILE=toolchains/arm-linux-gnueabihf.cmake \
#         -DPALMTREE_CROSS_SYSROOT=/path/with/armhf/libpng
# NEON on: -mfpu=neon -mfloat-abi=hard (Debian's armhf default is VFPv3-D16 without NEON).
# vsqrtq_f32 and vaddvq_f32 are aarch64-only intrinsics. ctest runs the tests through qemu-arm.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR armv7l)
set(PALMTREE_CROSS_TRIPLE arm-linux-gnueabihf)
set(CMAKE_C_COMPILER ${PALMTREE_CROSS_TRIPLE}-gcc)
set(CMAKE_CXX_COMPILER ${PALMTREE_CROSS_TRIPLE}-g++)
set(CMAKE_C_FLAGS_INIT "-march=armv7-a -mfpu=neon -mfloat-abi=hard")
set(CMAKE_CXX_FLAGS_INIT "-march=armv7-a -mfpu=neon -mfloat-abi=hard")

set(PALMTREE_CROSS_SYSROOT "" CACHE PATH "Extra root holding target libraries (libpng, zlib)")
set(CMAKE_FIND_ROOT_PATH /usr/${PALMTREE_CROSS_TRIPLE} ${PALMTREE_CROSS_SYSROOT} /)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
set(CMAKE_LIBRARY_ARCHITECTURE ${PALMTREE_CROSS_TRIPLE})
set(ENV{PKG_CONFIG_LIBDIR} "${PALMTREE_CROSS_SYSROOT}/usr/lib/${PALMTREE_CROSS_TRIPLE}/pkgconfig")

set(CMAKE_CROSSCOMPILING_EMULATOR qemu-arm;-L;/usr/${PALMTREE_CROSS_TRIPLE})
