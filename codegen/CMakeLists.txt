# Host tool: trained forests -> flatbuffer model file or generated C++ arrays (issue: codegen).
add_compile_options(${PALMTREE_HOST_COMPILE_OPTIONS})
find_package(CLI11 REQUIRED)
file(GLOB PALMTREE_CODEGEN_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(PALMTREE_CODEGEN_SOURCES)
  add_executable(palmtree-codegen ${PALMTREE_CODEGEN_SOURCES})
  set_target_properties(palmtree-codegen PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
  target_link_libraries(palmtree-codegen PRIVATE palmtree_train CLI11::CLI11)
endif()
