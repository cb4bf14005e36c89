# Host tool: trained forests -> flatbuffer model file or generated C++ arrays (issue: codegen).
file(GLOB PALMTREE_CODEGEN_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
if(PALMTREE_CODEGEN_SOURCES)
  add_executable(palmtree-codegen ${PALMTREE_CODEGEN_SOURCES})
  target_link_libraries(palmtree-codegen PRIVATE palmtree_train)
endif()
