# The embedded core: C++20, no exceptions, no RTTI, no heap after init, no iostream.
# Depends on Eigen and the flatbuffers headers (the model schema, models/palmtree.fbs) only.
find_program(PALMTREE_FLATC flatc REQUIRED)
find_path(PALMTREE_FLATBUFFERS_INCLUDE flatbuffers/flatbuffers.h REQUIRED)

# The schema header, generated into the build tree (never committed).
set(PALMTREE_SCHEMA ${PROJECT_SOURCE_DIR}/models/palmtree.fbs)
set(PALMTREE_GENERATED_DIR ${CMAKE_CURRENT_BINARY_DIR}/generated)
set(PALMTREE_SCHEMA_HEADER ${PALMTREE_GENERATED_DIR}/palmtree/palmtree_generated.h)
add_custom_command(
  OUTPUT ${PALMTREE_SCHEMA_HEADER}
  COMMAND ${PALMTREE_FLATC} --cpp --scoped-enums -o ${PALMTREE_GENERATED_DIR}/palmtree
          ${PALMTREE_SCHEMA}
  DEPENDS ${PALMTREE_SCHEMA}
  COMMENT "flatc: models/palmtree.fbs -> palmtree/palmtree_generated.h"
  VERBATIM)
add_custom_target(palmtree_schema DEPENDS ${PALMTREE_SCHEMA_HEADER})

file(GLOB PALMTREE_RUNTIME_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(palmtree_runtime STATIC ${PALMTREE_RUNTIME_SOURCES} ${PALMTREE_SCHEMA_HEADER})
add_library(palmtree::runtime ALIAS palmtree_runtime)
add_dependencies(palmtree_runtime palmtree_schema)
target_include_directories(palmtree_runtime PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:include>)
# The generated schema header and the flatbuffers headers: system includes, so their code is
# not held to the project's warning flags.
target_include_directories(palmtree_runtime SYSTEM PUBLIC
  $<BUILD_INTERFACE:${PALMTREE_GENERATED_DIR}> $<BUILD_INTERFACE:${PALMTREE_FLATBUFFERS_INCLUDE}>)
target_link_libraries(palmtree_runtime PUBLIC Eigen3::Eigen)
# x86-64: the forest traversal and the mean shift's sums also have 8-lane AVX2 kernels, in
# their own translation units (the only ones built with -mavx2), chosen at run time when the CPU
# has AVX2.
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-mavx2 PALMTREE_CXX_HAS_MAVX2)
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$" AND PALMTREE_CXX_HAS_MAVX2)
  set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/src/flat_forest_avx2.cpp
                              ${CMAKE_CURRENT_SOURCE_DIR}/src/meanshift_avx2.cpp
                              PROPERTIES COMPILE_OPTIONS "-mavx2")
  target_compile_definitions(palmtree_runtime PRIVATE PALMTREE_HAVE_AVX2_KERNEL)
endif()
target_compile_options(palmtree_runtime PRIVATE -fno-exceptions -fno-rtti)
# Eigen must not throw or assert-abort in the embedded core.
target_compile_definitions(palmtree_runtime PUBLIC EIGEN_MPL2_ONLY)
