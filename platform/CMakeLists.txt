# Host-side platform library (drawing, progress, sources) and the palmtree CLI.
find_package(CLI11 REQUIRED)
file(GLOB PALMTREE_PLATFORM_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(palmtree_platform STATIC ${PALMTREE_PLATFORM_SOURCES})
target_include_directories(palmtree_platform PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(palmtree_platform PUBLIC palmtree_train)

# Subcommands register themselves (see platform/src/cli/command.h); each lives in its own file.
file(GLOB PALMTREE_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/cli/*.cpp)
add_executable(palmtree ${PALMTREE_CLI_SOURCES})
set_target_properties(palmtree PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
target_link_libraries(palmtree PRIVATE palmtree_platform CLI11::CLI11)
target_compile_definitions(palmtree PRIVATE PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}")
