# cmake -P script run by ctest (tests/packaging/CMakeLists.txt): install, consume, run.
cmake_minimum_required(VERSION 3.25)
set(prefix ${WORK_DIR}/prefix)
file(REMOVE_RECURSE ${WORK_DIR})
file(MAKE_DIRECTORY ${WORK_DIR})

function(run_checked what)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "${what} failed (${rc}):\n${out}\n${err}")
  endif()
  set(LAST_OUTPUT "${out}" PARENT_SCOPE)
endfunction()

# 1. Install into the temporary prefix.
run_checked("cmake --install" ${CMAKE_COMMAND} --install ${BUILD_DIR} --prefix ${prefix})
file(GLOB_RECURSE config ${prefix}/*/palmtreeConfig.cmake)
file(GLOB_RECURSE pc ${prefix}/*/palmtree.pc)
file(GLOB_RECURSE lib ${prefix}/*/libpalmtree_runtime.a)
foreach(f config pc lib)
  if(NOT ${f})
    message(FATAL_ERROR "the install has no ${f} file under ${prefix}")
  endif()
endforeach()
if(NOT EXISTS ${prefix}/include/palmtree/pipeline.h OR NOT EXISTS ${prefix}/include/palmtree/types.h
   OR (EXISTS ${BUILD_DIR}/runtime/generated/palmtree/palmtree_generated.h
       AND NOT EXISTS ${prefix}/include/palmtree/palmtree_generated.h))
  message(FATAL_ERROR "the install lacks the runtime headers")
endif()
message(STATUS "installed: ${config} ${pc} ${lib}")

set(run_prefix "")
if(EMULATOR)
  string(REPLACE "|" ";" run_prefix "${EMULATOR}")
endif()

# 2. find_package(palmtree) consumer.
set(tc_args "")
if(TOOLCHAIN)
  set(tc_args -DCMAKE_TOOLCHAIN_FILE=${TOOLCHAIN})
endif()
# A sanitizer build installs an instrumented library: its consumers link the runtimes too.
set(san_flags "")
if(SANITIZE)
  set(san_flags -fsanitize=address,undefined)
  list(APPEND tc_args -DCMAKE_EXE_LINKER_FLAGS=-fsanitize=address,undefined)
endif()
run_checked("configure the find_package consumer"
  ${CMAKE_COMMAND} -S ${CONSUMER_DIR} -B ${WORK_DIR}/cmake-consumer -G ${GENERATOR}
  -DCMAKE_BUILD_TYPE=Release -DCMAKE_PREFIX_PATH=${prefix} ${tc_args})
run_checked("build the find_package consumer" ${CMAKE_COMMAND} --build ${WORK_DIR}/cmake-consumer)
run_checked("run the find_package consumer" ${run_prefix} ${WORK_DIR}/cmake-consumer/consumer)
message(STATUS "find_package consumer: ${LAST_OUTPUT}")
if(NOT LAST_OUTPUT MATCHES "palmtree [0-9]+\\.[0-9]+\\.[0-9]+ ok")
  message(FATAL_ERROR "unexpected consumer output: ${LAST_OUTPUT}")
endif()

# 3. pkg-config consumer.
if(NOT PKG_CONFIG)
  message(FATAL_ERROR "pkg-config is not installed")
endif()
get_filename_component(pcdir ${pc} DIRECTORY)
set(ENV{PKG_CONFIG_PATH} ${pcdir})
run_checked("pkg-config --cflags --libs palmtree" ${PKG_CONFIG} --cflags --libs palmtree)
string(STRIP "${LAST_OUTPUT}" flags)
separate_arguments(flags UNIX_COMMAND "${flags}")
message(STATUS "pkg-config palmtree: ${flags}")
run_checked("compile the pkg-config consumer"
  ${CXX} -std=c++20 -O1 ${san_flags} ${CONSUMER_DIR}/consumer.cpp -o ${WORK_DIR}/pc-consumer
  ${flags})
run_checked("run the pkg-config consumer" ${run_prefix} ${WORK_DIR}/pc-consumer)
message(STATUS "pkg-config consumer: ${LAST_OUTPUT}")
if(NOT LAST_OUTPUT MATCHES "palmtree [0-9]+\\.[0-9]+\\.[0-9]+ ok")
  message(FATAL_ERROR "unexpected consumer output: ${LAST_OUTPUT}")
endif()
