find_package(Catch2 2 REQUIRED)
include(Catch)
add_library(palmtree_test_main OBJECT main.cpp)
target_link_libraries(palmtree_test_main PUBLIC Catch2::Catch2)
# Catch2's main pulls in std::regex, which GCC 12 falsely flags (-Wmaybe-uninitialized) at
# the optimisation levels of the sanitizer build.
target_compile_options(palmtree_test_main PRIVATE -Wno-maybe-uninitialized)

# One test executable per area: tests/<area>/*.cpp -> test_<area>, unless the area has its
# own CMakeLists.txt.
# The command that starts the CLI from a test. A cross build's tests run under the emulator
# (qemu-user, no binfmt_misc on these machines), so they start the CLI through it too.
if(CMAKE_CROSSCOMPILING_EMULATOR)
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " _pt_emulator_cmd)
  set(PALMTREE_CLI_COMMAND "${_pt_emulator_cmd} $<TARGET_FILE:palmtree>")
else()
  set(PALMTREE_CLI_COMMAND "$<TARGET_FILE:palmtree>")
endif()
file(GLOB PALMTREE_TEST_AREAS LIST_DIRECTORIES true ${CMAKE_CURRENT_SOURCE_DIR}/*)
foreach(dir ${PALMTREE_TEST_AREAS})
  if(IS_DIRECTORY ${dir} AND EXISTS ${dir}/CMakeLists.txt)
    add_subdirectory(${dir})  # an area with its own rules (test libraries, fuzz targets)
  elseif(IS_DIRECTORY ${dir} AND NOT dir MATCHES "/data$")
    get_filename_component(area ${dir} NAME)
    file(GLOB srcs CONFIGURE_DEPENDS ${dir}/*.cpp)
    if(srcs)
      add_executable(test_${area} ${srcs} $<TARGET_OBJECTS:palmtree_test_main>)
      target_link_libraries(test_${area} PRIVATE palmtree_platform Catch2::Catch2)
      target_compile_definitions(test_${area} PRIVATE
        PALMTREE_TEST_DATA_DIR="${PALMTREE_TEST_DATA_DIR}" PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}"
        PALMTREE_CLI="${PALMTREE_CLI_COMMAND}")
      add_dependencies(test_${area} palmtree)
      catch_discover_tests(test_${area} TEST_PREFIX "${area}: " PROPERTIES TIMEOUT 600)
    endif()
  endif()
endforeach()
