# Install rules (included OPTIONAL by the root CMakeLists.txt): the embedded runtime as a static
# library with its C and C++ headers, a CMake package config (find_package(palmtree) ->
# palmtree::runtime) and a pkg-config file (pkg-config palmtree). Eigen is a public dependency
# (the headers use Eigen types). Check: tests/packaging/ installs into a temp prefix and builds a
# consumer both ways. Guide: docs/device.md, "Packaging".
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

set(PALMTREE_INSTALL_CMAKEDIR "${CMAKE_INSTALL_LIBDIR}/cmake/palmtree"
    CACHE STRING "Where the CMake package config is installed (relative to the prefix)")

# find_package(palmtree) gives palmtree::runtime (the alias used inside this tree as well).
set_target_properties(palmtree_runtime PROPERTIES EXPORT_NAME runtime)
install(TARGETS palmtree_runtime EXPORT palmtreeTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
# Only the API is installed (issue 28): the C API, the C++ Estimator and Model, and the headers
# they include. The stages, forests, features and the rest of runtime/include/palmtree stay
# internal to this tree, as libcamera keeps its internal/ headers; no installed header includes
# one of them (the packaging test checks both, tests/packaging/).
set(PALMTREE_PUBLIC_HEADERS palmtree.h estimator.h model.h types.h arena.h profiler.h stream.h
    thread_pool.h version.h)
list(TRANSFORM PALMTREE_PUBLIC_HEADERS PREPEND ${PROJECT_SOURCE_DIR}/runtime/include/palmtree/)
install(FILES ${PALMTREE_PUBLIC_HEADERS} DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/palmtree)
# (The flatbuffers schema header and the flatbuffers headers are the runtime's own business:
# model.cpp includes them, no installed header does.)
set(PALMTREE_PC_EXTRA_CFLAGS "")
install(EXPORT palmtreeTargets NAMESPACE palmtree:: FILE palmtreeTargets.cmake
        DESTINATION ${PALMTREE_INSTALL_CMAKEDIR})

# The runtime's public link dependencies decide what the package config looks up and what the
# pkg-config file requires (Eigen today; Threads and flatbuffers when the runtime links them).
get_target_property(_pt_deps palmtree_runtime INTERFACE_LINK_LIBRARIES)
if(NOT _pt_deps)
  set(_pt_deps "")
endif()
set(PALMTREE_FIND_DEPENDENCIES "")
set(PALMTREE_PC_REQUIRES "")
set(PALMTREE_PC_LIBS_PRIVATE "")
foreach(dep IN LISTS _pt_deps)
  if(dep STREQUAL "Eigen3::Eigen")
    string(APPEND PALMTREE_FIND_DEPENDENCIES "find_dependency(Eigen3 3.3 NO_MODULE)\n")
    list(APPEND PALMTREE_PC_REQUIRES "eigen3")
  elseif(dep STREQUAL "Threads::Threads")
    string(APPEND PALMTREE_FIND_DEPENDENCIES "find_dependency(Threads)\n")
    string(APPEND PALMTREE_PC_LIBS_PRIVATE " -pthread")
  elseif(dep MATCHES "^flatbuffers::")
    string(APPEND PALMTREE_FIND_DEPENDENCIES "find_dependency(flatbuffers)\n")
    list(APPEND PALMTREE_PC_REQUIRES "flatbuffers")
  endif()
endforeach()
list(JOIN PALMTREE_PC_REQUIRES ", " PALMTREE_PC_REQUIRES)
# Compile definitions the headers rely on (EIGEN_MPL2_ONLY) go into the pkg-config Cflags too.
get_target_property(_pt_defs palmtree_runtime INTERFACE_COMPILE_DEFINITIONS)
set(PALMTREE_PC_CFLAGS "${PALMTREE_PC_EXTRA_CFLAGS}")
if(_pt_defs)
  foreach(d IN LISTS _pt_defs)
    if(NOT d MATCHES "\\$<")
      string(APPEND PALMTREE_PC_CFLAGS " -D${d}")
    endif()
  endforeach()
endif()

configure_package_config_file(${CMAKE_CURRENT_LIST_DIR}/palmtreeConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/palmtreeConfig.cmake
  INSTALL_DESTINATION ${PALMTREE_INSTALL_CMAKEDIR})
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/palmtreeConfigVersion.cmake
  VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/palmtreeConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/palmtreeConfigVersion.cmake
        DESTINATION ${PALMTREE_INSTALL_CMAKEDIR})

# Relocatable: the prefix is found from the .pc file's own place (cmake --install --prefix X).
file(RELATIVE_PATH PALMTREE_PC_TO_PREFIX "/prefix/${CMAKE_INSTALL_LIBDIR}/pkgconfig" "/prefix")
string(REGEX REPLACE "/$" "" PALMTREE_PC_TO_PREFIX "${PALMTREE_PC_TO_PREFIX}")
configure_file(${CMAKE_CURRENT_LIST_DIR}/palmtree.pc.in ${CMAKE_CURRENT_BINARY_DIR}/palmtree.pc
               @ONLY)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/palmtree.pc
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
