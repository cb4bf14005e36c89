# Examples (added by the root CMakeLists.txt when this file exists).
#
# firmware/: palmtree_firmware, a firmware-like V4L2 capture loop that links the runtime and a
# generated-array model (palmtree-codegen --cpp) statically and checks that it never allocates
# after streaming starts (docs/device.md, "Firmware-like example").
set(PALMTREE_FIRMWARE_MODEL "${PROJECT_SOURCE_DIR}/models/default.ptpm"
    CACHE FILEPATH "Trained pose model compiled into palmtree_firmware")
set(PALMTREE_FIRMWARE_MODEL_DIR "" CACHE PATH
    "Directory with default_model.h/.cpp from palmtree-codegen --cpp --name default_model (cross builds take them from a host build)")
option(PALMTREE_FIRMWARE_STATIC "Link palmtree_firmware fully static (-static)" OFF)

set(_fw_gen ${CMAKE_CURRENT_BINARY_DIR}/firmware_model)
if(PALMTREE_FIRMWARE_MODEL_DIR)
  set(_fw_model_dir ${PALMTREE_FIRMWARE_MODEL_DIR})
  set(_fw_model_cpp ${PALMTREE_FIRMWARE_MODEL_DIR}/default_model.cpp)
elseif(NOT CMAKE_CROSSCOMPILING AND TARGET palmtree-codegen)
  add_custom_command(
    OUTPUT ${_fw_gen}/default_model.cpp ${_fw_gen}/default_model.h
    COMMAND ${CMAKE_COMMAND} -E make_directory ${_fw_gen}
    COMMAND palmtree-codegen ${PALMTREE_FIRMWARE_MODEL} --compact --cpp ${_fw_gen} --name default_model
            --check-frames 0
    DEPENDS palmtree-codegen ${PALMTREE_FIRMWARE_MODEL}
    COMMENT "palmtree-codegen --cpp: the firmware's model array"
    VERBATIM)
  set(_fw_model_dir ${_fw_gen})
  set(_fw_model_cpp ${_fw_gen}/default_model.cpp)
else()
  message(STATUS "palmtree_firmware: skipped (a cross build needs -DPALMTREE_FIRMWARE_MODEL_DIR "
                 "from a host build's examples/firmware_model)")
  return()
endif()

add_executable(palmtree_firmware firmware/firmware.cpp ${_fw_model_cpp})
target_include_directories(palmtree_firmware PRIVATE ${_fw_model_dir})
target_link_libraries(palmtree_firmware PRIVATE palmtree_runtime)
target_compile_options(palmtree_firmware PRIVATE -fno-exceptions -fno-rtti)
# The app replaces the global operator new/delete (malloc/free underneath) to count heap use;
# GCC 12 then flags new[] -> free() once delete[] is inlined (seen in the ASan build): a false
# positive for a matched replacement pair.
target_compile_options(palmtree_firmware PRIVATE -Wno-mismatched-new-delete)
if(PALMTREE_FIRMWARE_STATIC)
  target_link_options(palmtree_firmware PRIVATE -static)
endif()

# End to end against the LD_PRELOAD fake /dev/video0 (tests/v4l2): 5 frames, no heap use after
# the start.
if(PALMTREE_BUILD_TESTS AND TARGET fake_v4l2_preload AND NOT CMAKE_CROSSCOMPILING
   AND NOT PALMTREE_FIRMWARE_STATIC)
  set(_fw_env LD_PRELOAD=$<TARGET_FILE:fake_v4l2_preload> FAKE_V4L2_FPS=100)
  if(PALMTREE_SANITIZE)
    list(APPEND _fw_env ASAN_OPTIONS=verify_asan_link_order=0)
  endif()
  add_test(NAME "v4l2 firmware: 5 frames from the fake camera, no heap use after start"
           COMMAND ${CMAKE_COMMAND} -E env ${_fw_env} $<TARGET_FILE:palmtree_firmware>
                   /dev/video0 5)
  set_tests_properties("v4l2 firmware: 5 frames from the fake camera, no heap use after start"
    PROPERTIES TIMEOUT 300 PASS_REGULAR_EXPRESSION
    "frames 5, drops [0-9]+\nheap at init: [0-9]+ bytes in [0-9]+ calls\nheap calls after start: 0, heap bytes in use changed by 0\n")
endif()
