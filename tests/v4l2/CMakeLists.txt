# V4L2 tests: unit tests against the in-process fake device, plus end-to-end tests that run
# real programs with LD_PRELOAD=fake_v4l2_preload (a fake /dev/video0 backed by a memfd).

# The preload library is built without sanitizers even in the ASan build: a non-ASan library
# preloaded into an ASan program works with ASAN_OPTIONS=verify_asan_link_order=0 (the e2e tests
# set it), while an ASan-instrumented preload would need the ASan runtime loaded before it.
add_library(fake_v4l2_preload SHARED fake_v4l2_preload.cpp fake_v4l2_device.cpp)
get_target_property(_fv_copts fake_v4l2_preload COMPILE_OPTIONS)
get_target_property(_fv_lopts fake_v4l2_preload LINK_OPTIONS)
if(_fv_copts)
  list(FILTER _fv_copts EXCLUDE REGEX "sanitize")
  set_property(TARGET fake_v4l2_preload PROPERTY COMPILE_OPTIONS ${_fv_copts})
endif()
if(_fv_lopts)
  list(FILTER _fv_lopts EXCLUDE REGEX "sanitize")
  set_property(TARGET fake_v4l2_preload PROPERTY LINK_OPTIONS "${_fv_lopts}")
endif()
target_link_libraries(fake_v4l2_preload PRIVATE ${CMAKE_DL_LIBS} Threads::Threads)

# A small capture program the e2e tests run under the preload library.
add_executable(v4l2_probe v4l2_probe.cpp fake_v4l2_device.cpp)
target_link_libraries(v4l2_probe PRIVATE palmtree_platform)

file(GLOB _v4l2_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
add_executable(test_v4l2 ${_v4l2_tests} fake_v4l2_device.cpp $<TARGET_OBJECTS:palmtree_test_main>)
target_link_libraries(test_v4l2 PRIVATE palmtree_platform Catch2::Catch2)
target_compile_definitions(test_v4l2 PRIVATE
  PALMTREE_TEST_DATA_DIR="${PALMTREE_TEST_DATA_DIR}" PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}"
  PALMTREE_CLI="$<TARGET_FILE:palmtree>"
  FAKE_V4L2_PRELOAD_LIB="$<TARGET_FILE:fake_v4l2_preload>"
  V4L2_PROBE="$<TARGET_FILE:v4l2_probe>"
  PALMTREE_TEST_SANITIZE=$<BOOL:${PALMTREE_SANITIZE}>)
add_dependencies(test_v4l2 palmtree fake_v4l2_preload v4l2_probe)
catch_discover_tests(test_v4l2 TEST_PREFIX "v4l2: " PROPERTIES TIMEOUT 600)
