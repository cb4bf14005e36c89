# libFuzzer targets (clang -fsanitize=fuzzer): the model loaders (.ptm, .ptn), the frame readers
# and the recording reader (.ptrec).
# Not part of the default build: scripts/fuzz.sh configures its own build directory with
# clang and -DPALMTREE_FUZZ=ON (and the sanitizer/coverage flags for every library).
option(PALMTREE_FUZZ "Build the libFuzzer targets (clang only)" OFF)
if(NOT PALMTREE_FUZZ)
  return()
endif()
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "PALMTREE_FUZZ needs clang (libFuzzer); use scripts/fuzz.sh")
endif()
# fuzz_frame needs only the trainer's frame readers: they are compiled into a library of their
# own here, so that the fuzz build does not compile the whole trainer (renderer, learners),
# which took most of its time. fuzz_model needs the runtime alone.
find_package(PNG REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
set(_fuzz_readers load_frame msra nyu icvl png_depth png_io ds_tree)
list(TRANSFORM _fuzz_readers PREPEND ${PROJECT_SOURCE_DIR}/train/src/)
list(TRANSFORM _fuzz_readers APPEND .cpp)
add_library(palmtree_fuzz_readers STATIC ${_fuzz_readers})
# (its files are batched differently from the trainer's, where their internal names clash)
set_target_properties(palmtree_fuzz_readers PROPERTIES UNITY_BUILD OFF)
target_include_directories(palmtree_fuzz_readers PUBLIC ${PROJECT_SOURCE_DIR}/train/include)
target_link_libraries(palmtree_fuzz_readers PUBLIC palmtree_runtime PNG::PNG
                                                   nlohmann_json::nlohmann_json)
# fuzz_recording: the .ptrec reader, compiled alone (it needs no other platform code).
add_library(palmtree_fuzz_recording STATIC ${PROJECT_SOURCE_DIR}/platform/src/recording.cpp
                                           ${PROJECT_SOURCE_DIR}/platform/src/default_intrinsics.cpp)
target_include_directories(palmtree_fuzz_recording PUBLIC ${PROJECT_SOURCE_DIR}/platform/include
                                                         ${PROJECT_SOURCE_DIR}/train/include)
target_link_libraries(palmtree_fuzz_recording PUBLIC palmtree_runtime)
# Each model loader has a parse-and-verify target (fast) and a run-what-loads target.
foreach(target fuzz_model fuzz_model_run fuzz_normal_tree fuzz_normal_tree_run fuzz_frame
               fuzz_recording)
  add_executable(${target} ${CMAKE_CURRENT_SOURCE_DIR}/${target}.cpp)
  target_compile_options(${target} PRIVATE -fsanitize=fuzzer)
  target_link_options(${target} PRIVATE -fsanitize=fuzzer)
endforeach()
foreach(target fuzz_model fuzz_model_run fuzz_normal_tree fuzz_normal_tree_run)
  target_link_libraries(${target} PRIVATE palmtree_runtime)
endforeach()
target_link_libraries(fuzz_recording PRIVATE palmtree_fuzz_recording)
target_link_libraries(fuzz_frame PRIVATE palmtree_fuzz_readers)
