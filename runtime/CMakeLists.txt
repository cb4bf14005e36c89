# The embedded core: C++20, no exceptions, no RTTI, no heap after init, no iostream.
# Depends on Eigen (and flatbuffers, once the model schema lands) only.
file(GLOB PALMTREE_RUNTIME_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(palmtree_runtime STATIC ${PALMTREE_RUNTIME_SOURCES})
add_library(palmtree::runtime ALIAS palmtree_runtime)
target_include_directories(palmtree_runtime PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:include>)
target_link_libraries(palmtree_runtime PUBLIC Eigen3::Eigen)
target_compile_options(palmtree_runtime PRIVATE -fno-exceptions -fno-rtti)
# Eigen must not throw or assert-abort in the embedded core.
target_compile_definitions(palmtree_runtime PUBLIC EIGEN_MPL2_ONLY)
