# Host-side platform library (drawing, progress, sources) and the palmtree CLI.
add_compile_options(${PALMTREE_HOST_COMPILE_OPTIONS})
find_package(CLI11 REQUIRED)
file(GLOB PALMTREE_PLATFORM_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(palmtree_platform STATIC ${PALMTREE_PLATFORM_SOURCES})
target_include_directories(palmtree_platform PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(palmtree_platform PUBLIC palmtree_codegen)

# libcamera source (platform/src/libcamera_source.cpp): its camera side is compiled only when
# libcamera-dev is found (pkg-config libcamera) and not cross-compiling; the format helpers are
# always built.
option(PALMTREE_WITH_LIBCAMERA "Build the libcamera source when libcamera-dev is found" ON)
if(PALMTREE_WITH_LIBCAMERA AND NOT CMAKE_CROSSCOMPILING)
  find_package(PkgConfig QUIET)
  if(PKG_CONFIG_FOUND)
    pkg_check_modules(LIBCAMERA QUIET IMPORTED_TARGET libcamera)
  endif()
endif()
if(LIBCAMERA_FOUND)
  # libcamera (and GnuTLS, LTTng ... behind it) only in the module that opens cameras
  # (train/module.h): palmtree_platform does not link it.
  palmtree_add_module(palmtree-libcamera ${CMAKE_CURRENT_SOURCE_DIR}/modules/libcamera_module.cpp
                      ${CMAKE_CURRENT_SOURCE_DIR}/src/libcamera_format.cpp)
  target_include_directories(palmtree-libcamera PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/include
                             $<TARGET_PROPERTY:palmtree_runtime,INTERFACE_INCLUDE_DIRECTORIES>)
  target_link_libraries(palmtree-libcamera PRIVATE PkgConfig::LIBCAMERA)
  add_dependencies(palmtree_platform palmtree-libcamera)
  target_compile_definitions(palmtree_platform PUBLIC PALMTREE_HAVE_LIBCAMERA=1)
  message(STATUS "libcamera ${LIBCAMERA_VERSION}: the libcamera source is built (module)")
else()
  message(STATUS "libcamera not found (or disabled): the libcamera source is not built")
endif()

# Subcommands register themselves (see platform/src/cli/command.h); each lives in its own file.
file(GLOB PALMTREE_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/cli/*.cpp)
add_executable(palmtree ${PALMTREE_CLI_SOURCES})
set_target_properties(palmtree PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
target_link_libraries(palmtree PRIVATE palmtree_platform CLI11::CLI11)
target_compile_definitions(palmtree PRIVATE PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}")
if(PALMTREE_PCH)
  target_precompile_headers(palmtree PRIVATE <CLI/CLI.hpp> <nlohmann/json.hpp>)
endif()
