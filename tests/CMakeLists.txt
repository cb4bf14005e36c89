# Extra compile options for the test programs only (the libraries they test keep the build's
# flags): the release preset and the cross builds use -O1, which compiles the test code a
# quarter faster than -O3 (36 s -> 27 s for test_core); the code under test is optimised as
# usual. (-O0 is no good: test code inlines Eigen, which at -O0 is
# tens of times slower.)
set(PALMTREE_TEST_COMPILE_OPTIONS "" CACHE STRING "Extra compile options of the test programs")
add_compile_options(${PALMTREE_TEST_COMPILE_OPTIONS})
find_package(Catch2 2 REQUIRED)
include(Catch)
add_library(palmtree_test_main OBJECT main.cpp)
target_link_libraries(palmtree_test_main PUBLIC Catch2::Catch2)
# Catch2's main pulls in std::regex, which GCC 12 falsely flags (-Wmaybe-uninitialized) at
# the optimisation levels of the sanitizer build.
target_compile_options(palmtree_test_main PRIVATE -Wno-maybe-uninitialized)
# Catch2's implementation is the single largest unit of every build (50 s under ASan at -O1):
# it is compiled at -O0 and, in the sanitizer build, without instrumentation (the test code
# and the code under test keep theirs).
target_compile_options(palmtree_test_main PRIVATE -O0
                       $<$<BOOL:${PALMTREE_SANITIZE}>:-fno-sanitize=all>)

# One test executable per area: tests/<area>/*.cpp -> test_<area>, unless the area has its
# own CMakeLists.txt.
# The command that starts the CLI from a test. A cross build's tests run under the emulator
# (qemu-user, no binfmt_misc on these machines), so they start the CLI through it too.
if(CMAKE_CROSSCOMPILING_EMULATOR)
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " _pt_emulator_cmd)
  set(PALMTREE_CLI_COMMAND "${_pt_emulator_cmd} $<TARGET_FILE:palmtree>")
  # Tests that loop over many frames run fewer under the emulator (the native run does all).
  add_compile_definitions(PALMTREE_EMULATED=1)
else()
  set(PALMTREE_CLI_COMMAND "$<TARGET_FILE:palmtree>")
endif()
# Areas that test the runtime only and link nothing else (the armhf cross build runs them):
# core holds the runtime-only tests (arena, types, SIMD, eig3, PCA normals, frames, mean shift).
set(PALMTREE_RUNTIME_TEST_AREAS core)
# Test areas left out of this build (a list of names under tests/): the aarch64 cross build
# leaves out the host-side data tools' areas, renderer and eval (scripts/cross-test.sh), which
# run natively and under the sanitizers.
set(PALMTREE_SKIP_TEST_AREAS "" CACHE STRING "Test areas (tests/<area>) not built")
file(GLOB PALMTREE_TEST_AREAS LIST_DIRECTORIES true ${CMAKE_CURRENT_SOURCE_DIR}/*)
foreach(dir ${PALMTREE_TEST_AREAS})
  get_filename_component(area ${dir} NAME)
  if(area IN_LIST PALMTREE_SKIP_TEST_AREAS)
    continue()
  endif()
  if(IS_DIRECTORY ${dir} AND EXISTS ${dir}/CMakeLists.txt)
    add_subdirectory(${dir})  # an area with its own rules (test libraries, fuzz targets)
  elseif(IS_DIRECTORY ${dir} AND NOT dir MATCHES "/data$")
    file(GLOB srcs CONFIGURE_DEPENDS ${dir}/*.cpp)
    if(srcs)
      add_executable(test_${area} ${srcs} $<TARGET_OBJECTS:palmtree_test_main>)
      target_compile_definitions(test_${area} PRIVATE
        PALMTREE_TEST_DATA_DIR="${PALMTREE_TEST_DATA_DIR}" PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}"
        PALMTREE_CLI="${PALMTREE_CLI_COMMAND}")
      if(area IN_LIST PALMTREE_RUNTIME_TEST_AREAS)
        # The runtime alone: these build (and cross-build) without train/, platform/ or the CLI.
        target_link_libraries(test_${area} PRIVATE palmtree_runtime Catch2::Catch2 Threads::Threads)
      else()
        target_link_libraries(test_${area} PRIVATE palmtree_platform Catch2::Catch2)
        add_dependencies(test_${area} palmtree)
      endif()
      catch_discover_tests(test_${area} TEST_PREFIX "${area}: " PROPERTIES TIMEOUT 600)
    endif()
  endif()
endforeach()

# The NYU .mat tests write joint_data.mat files with libmatio when train/ found it.
if(TARGET test_datasets AND TARGET PkgConfig::MATIO)
  target_compile_definitions(test_datasets PRIVATE PALMTREE_TEST_HAVE_MATIO=1)
  target_link_libraries(test_datasets PRIVATE PkgConfig::MATIO)
endif()

# The data-parallel trainer's mpirun tests, in builds with Open MPI (PALMTREE_MPI).
if(TARGET test_training AND PALMTREE_MPI)
  target_compile_definitions(test_training PRIVATE PALMTREE_TEST_HAVE_MPI=1)
endif()

# The CLI links neither libcamera nor libmatio (nor what they pull in): they are plugin modules
# (train/module.h), loaded only by the commands that use them.
if(CMAKE_READELF)
  add_test(NAME "modules: the palmtree executable needs no libcamera, libmatio or HDF5"
           COMMAND sh -c "out=$(\"$0\" -d \"$1\") && echo \"$out\" | grep -q 'NEEDED.*libc\\.so' && ! echo \"$out\" | grep -E 'NEEDED.*(libcamera|libmatio|libhdf5|libgnutls)'"
                   ${CMAKE_READELF} $<TARGET_FILE:palmtree>)
endif()
