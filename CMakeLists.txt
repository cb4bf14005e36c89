cmake_minimum_required(VERSION 3.25)
project(palmtree VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(PALMTREE_WERROR "Treat warnings as errors" ON)
option(PALMTREE_SANITIZE "Build with ASan + UBSan" OFF)
option(PALMTREE_BUILD_TESTS "Build the tests" ON)
option(PALMTREE_BUILD_BENCH "Build the benchmarks" ON)
option(PALMTREE_NATIVE "Tune for the build machine (-march=native)" OFF)
# A precompiled header for the CLI, whose every subcommand file includes the heavy
# header-only CLI11 (and most nlohmann_json): parsed once instead of once per file. Not for the
# tests: with Catch2 precompiled, GCC 12 raises a false -Warray-bounds on std::string
# concatenation at -O3 in test code (an -Werror failure), which it does not without it.
option(PALMTREE_PCH "Precompile CLI11 and nlohmann_json for the CLI" ON)
# Unity builds: each target's sources are compiled in batches of up to 8 files per unit, so the
# heavy headers (Eigen, Catch2, CLI11, nlohmann_json) are parsed and their inline code generated
# once per batch instead of once per file, which keeps CI's three full builds (release, ASan,
# aarch64) inside its time. A file's internal names must then be unique within its target.
option(PALMTREE_UNITY "Unity builds (batches of 8 files per compile unit)" ON)
if(PALMTREE_UNITY)
  set(CMAKE_UNITY_BUILD ON)
  set(CMAKE_UNITY_BUILD_BATCH_SIZE 8)
endif()

add_compile_options(-Wall -Wextra -Wpedantic -Wno-psabi)
# No fused multiply-add contraction: every architecture rounds each operation the same way, so
# the scalar reference, SSE2 and NEON give the same bits (runtime/include/palmtree/simd.h). GCC
# contracts by default on aarch64, which has FMA in its base instruction set.
add_compile_options(-ffp-contract=off)
if(PALMTREE_WERROR)
  add_compile_options(-Werror)
endif()
if(PALMTREE_NATIVE)
  add_compile_options(-march=native)
endif()
if(PALMTREE_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(Threads REQUIRED)

# Shared test data (real frames) live in tests/data.
set(PALMTREE_TEST_DATA_DIR "${CMAKE_CURRENT_SOURCE_DIR}/tests/data")
set(PALMTREE_MODELS_DIR "${CMAKE_CURRENT_SOURCE_DIR}/models")

# Extra compile options of the host-side code only (train/, codegen/, platform/; the runtime,
# the tests and the examples keep theirs): the cross builds use -O1, which compiles it about a
# third faster than -O3 (the trainer's larger unit for aarch64: 50 s -> 32 s). There it is built
# for the tests and the CLI smoke run under qemu; the runtime keeps the build's optimisation.
set(PALMTREE_HOST_COMPILE_OPTIONS "" CACHE STRING "Extra compile options of train/, codegen/, platform/")
add_subdirectory(runtime)
if(PALMTREE_SANITIZE)
  # ASan's use-after-scope instrumentation (poisoning every local whose address escapes, at
  # each scope's entry and exit) makes the sanitizer build compile about 30 % slower, and
  # UBSan's vptr check (dynamic type of every member call on a polymorphic object) another
  # 5-13 %. Both stay on for runtime/, the embedded part, above (built without RTTI, it has
  # no vptr checks in any case); the host tools and the tests, added below, keep every other
  # ASan and UBSan check. Measured on the largest units: 106 s -> 76 s (trainer), 106 s ->
  # 70 s -> 61 s (test_core).
  add_compile_options(-fno-sanitize-address-use-after-scope -fno-sanitize=vptr)
endif()
add_subdirectory(train)
add_subdirectory(codegen)
add_subdirectory(platform)
if(PALMTREE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(PALMTREE_BUILD_BENCH)
  add_subdirectory(bench)
endif()
# Install rules, pkg-config and CMake package config (issue: device/packaging).
include(${CMAKE_CURRENT_SOURCE_DIR}/cmake/install.cmake OPTIONAL)
# Examples (the firmware-like app) build when their folder exists.
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/examples/CMakeLists.txt)
  add_subdirectory(examples)
endif()
