# The codegen library: trained forests -> the runtime's flat layout (flatten, quantise), the
# .ptm writer, the equivalence check of a flattened model against its trained one. Linked by
# its CLI (palmtree-codegen: a .ptm file or generated C++ arrays), the platform commands and
# the tests. Host only (it builds on the trainer's types).
add_compile_options(${PALMTREE_HOST_COMPILE_OPTIONS})
find_package(CLI11 REQUIRED)
file(GLOB PALMTREE_CODEGEN_LIB_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(palmtree_codegen STATIC ${PALMTREE_CODEGEN_LIB_SOURCES})
add_library(palmtree::codegen ALIAS palmtree_codegen)
target_include_directories(palmtree_codegen PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(palmtree_codegen PUBLIC palmtree_train)
add_executable(palmtree-codegen ${CMAKE_CURRENT_SOURCE_DIR}/main.cpp)
set_target_properties(palmtree-codegen PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
target_link_libraries(palmtree-codegen PRIVATE palmtree_codegen CLI11::CLI11)
