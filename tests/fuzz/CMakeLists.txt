# libFuzzer targets (clang -fsanitize=fuzzer): the model loader and the frame readers.
# Not part of the default build: scripts/fuzz.sh configures its own build directory with
# clang and -DPALMTREE_FUZZ=ON (and the sanitizer/coverage flags for every library).
option(PALMTREE_FUZZ "Build the libFuzzer targets (clang only)" OFF)
if(NOT PALMTREE_FUZZ)
  return()
endif()
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "PALMTREE_FUZZ needs clang (libFuzzer); use scripts/fuzz.sh")
endif()
foreach(target fuzz_model fuzz_frame)
  add_executable(${target} ${CMAKE_CURRENT_SOURCE_DIR}/${target}.cpp)
  target_link_libraries(${target} PRIVATE palmtree_train)
  target_compile_options(${target} PRIVATE -fsanitize=fuzzer)
  target_link_options(${target} PRIVATE -fsanitize=fuzzer)
endforeach()
