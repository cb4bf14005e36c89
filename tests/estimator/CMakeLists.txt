# tests/estimator: the Estimator, thread pool, profiler and arena tests (Catch2, with a malloc
# hook counting heap allocations per frame) and the C API test, written in C.
file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(test_estimator ${srcs} $<TARGET_OBJECTS:palmtree_test_main>)
target_link_libraries(test_estimator PRIVATE palmtree_platform Catch2::Catch2)
target_compile_definitions(test_estimator PRIVATE
  PALMTREE_TEST_DATA_DIR="${PALMTREE_TEST_DATA_DIR}" PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}"
  PALMTREE_CLI="${PALMTREE_CLI_COMMAND}")
add_dependencies(test_estimator palmtree)
catch_discover_tests(test_estimator TEST_PREFIX "estimator: " PROPERTIES TIMEOUT 600)

# The C API from C: compiled as C90 (no C++ in the translation unit), linked with the runtime.
file(GLOB c_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.c)
if(c_srcs)
  add_executable(test_estimator_c ${c_srcs})
  set_target_properties(test_estimator_c PROPERTIES C_STANDARD 90 C_STANDARD_REQUIRED ON
    C_EXTENSIONS OFF LINKER_LANGUAGE CXX)
  target_link_libraries(test_estimator_c PRIVATE palmtree_runtime Threads::Threads)
  target_compile_definitions(test_estimator_c PRIVATE PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}")
  add_test(NAME "estimator: C API from C" COMMAND test_estimator_c)
  set_tests_properties("estimator: C API from C" PROPERTIES TIMEOUT 600)
endif()
