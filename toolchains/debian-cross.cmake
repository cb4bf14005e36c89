# Shared part of the Debian cross toolchain files (aarch64-linux-gnu.cmake,
# arm-linux-gnueabihf.cmake). The including file sets CMAKE_SYSTEM_PROCESSOR,
# PALMTREE_CROSS_TRIPLE and PALMTREE_QEMU (qemu-aarch64, qemu-arm) first.
set(CMAKE_SYSTEM_NAME Linux)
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

# ctest (and build-time tools such as palmtree-codegen) run target programs through qemu-user.
set(CMAKE_CROSSCOMPILING_EMULATOR ${PALMTREE_QEMU};-L;/usr/${PALMTREE_CROSS_TRIPLE})
