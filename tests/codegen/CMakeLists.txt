# test_codegen: the flat forest layout, the .ptm format and the generated C++ arrays.
# Self-managed (instead of the default tests/<area> rule) because it compiles the output of
# `palmtree-codegen --cpp` for the bundled default model into the test.
set(PALMTREE_CODEGEN_TEST_GEN ${CMAKE_CURRENT_BINARY_DIR}/generated)
add_custom_command(
  OUTPUT ${PALMTREE_CODEGEN_TEST_GEN}/test_model.cpp ${PALMTREE_CODEGEN_TEST_GEN}/test_model.h
  COMMAND palmtree-codegen ${PALMTREE_MODELS_DIR}/default.ptpm --compact --cpp ${PALMTREE_CODEGEN_TEST_GEN}
          --name test_model --check-frames 2
  DEPENDS palmtree-codegen ${PALMTREE_MODELS_DIR}/default.ptpm
  COMMENT "palmtree-codegen --cpp: default.ptpm -> test_model.cpp/.h"
  VERBATIM)
file(GLOB PALMTREE_CODEGEN_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(test_codegen ${PALMTREE_CODEGEN_TEST_SOURCES}
                            ${PALMTREE_CODEGEN_TEST_GEN}/test_model.cpp
                            $<TARGET_OBJECTS:palmtree_test_main>)
target_include_directories(test_codegen PRIVATE ${PALMTREE_CODEGEN_TEST_GEN})
target_link_libraries(test_codegen PRIVATE palmtree_platform Catch2::Catch2)
target_compile_definitions(test_codegen PRIVATE
  PALMTREE_TEST_DATA_DIR="${PALMTREE_TEST_DATA_DIR}" PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}"
  PALMTREE_CLI="${PALMTREE_CLI_COMMAND}")
add_dependencies(test_codegen palmtree)
catch_discover_tests(test_codegen TEST_PREFIX "codegen: " PROPERTIES TIMEOUT 600)
