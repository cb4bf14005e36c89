# Host library: synthetic renderer, dataset readers/writers, learners. Exceptions allowed.
add_compile_options(${PALMTREE_HOST_COMPILE_OPTIONS})
find_package(PNG REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
file(GLOB PALMTREE_TRAIN_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(palmtree_train STATIC ${PALMTREE_TRAIN_SOURCES})
add_library(palmtree::train ALIAS palmtree_train)
target_include_directories(palmtree_train PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(palmtree_train PUBLIC palmtree_runtime PNG::PNG nlohmann_json::nlohmann_json
                                            Threads::Threads)

# NYU's joint_data.mat through libmatio (Debian libmatio-dev), host builds only: cross builds
# (toolchains/) have no target libmatio and compile the reader out (a clear error at run time).
if(NOT CMAKE_CROSSCOMPILING)
  find_package(PkgConfig QUIET)
  if(PkgConfig_FOUND)
    pkg_check_modules(MATIO QUIET IMPORTED_TARGET GLOBAL matio)
  endif()
endif()
# Plugin modules (train/module.h) are built next to the palmtree executable; module.cpp also
# searches this directory, for the tests and benchmarks that live elsewhere in the tree.
set(PALMTREE_MODULE_DIR ${CMAKE_BINARY_DIR} CACHE INTERNAL "where the plugin modules are built")
set_source_files_properties(${CMAKE_CURRENT_SOURCE_DIR}/src/module.cpp PROPERTIES
                            COMPILE_DEFINITIONS PALMTREE_MODULE_BUILD_DIR="${PALMTREE_MODULE_DIR}"
                            SKIP_UNITY_BUILD_INCLUSION ON)
target_link_libraries(palmtree_train PUBLIC ${CMAKE_DL_LIBS})

# palmtree_add_module(NAME SOURCES...): a plugin module libNAME.so in PALMTREE_MODULE_DIR that
# exports only its entry points (default visibility) and leaves no symbol undefined.
function(palmtree_add_module name)
  add_library(${name} MODULE ${ARGN})
  set_target_properties(${name} PROPERTIES PREFIX "lib" LIBRARY_OUTPUT_DIRECTORY
                        ${PALMTREE_MODULE_DIR} CXX_VISIBILITY_PRESET hidden
                        VISIBILITY_INLINES_HIDDEN ON UNITY_BUILD OFF)
  target_link_options(${name} PRIVATE -Wl,--no-undefined)
endfunction()

if(MATIO_FOUND)
  target_compile_definitions(palmtree_train PRIVATE PALMTREE_HAVE_MATIO=1)
  # libmatio (and HDF5 behind it) only in the module that reads the .mat files.
  palmtree_add_module(palmtree-nyu-mat ${CMAKE_CURRENT_SOURCE_DIR}/modules/nyu_mat_module.cpp)
  target_link_libraries(palmtree-nyu-mat PRIVATE PkgConfig::MATIO)
  add_dependencies(palmtree_train palmtree-nyu-mat)
  message(STATUS "palmtree: NYU .mat reader with libmatio ${MATIO_VERSION} (module)")
else()
  message(STATUS "palmtree: libmatio not found (or cross build): NYU .mat reader compiled out")
endif()

# Data-parallel training on Open MPI (Debian libopenmpi-dev): host builds only. The runtime never
# links MPI; without it (cross builds, or PALMTREE_MPI=OFF) train/ has the one-rank communicator.
if(NOT CMAKE_CROSSCOMPILING)
  find_package(MPI QUIET COMPONENTS C)
endif()
if(MPI_C_FOUND)
  set(_pt_mpi_default ON)
else()
  set(_pt_mpi_default OFF)
endif()
option(PALMTREE_MPI "Data-parallel training on Open MPI (host builds)" ${_pt_mpi_default})
if(PALMTREE_MPI)
  if(NOT MPI_C_FOUND)
    message(FATAL_ERROR "PALMTREE_MPI is ON but MPI was not found (apt-get install libopenmpi-dev)")
  endif()
  # The C API only (Open MPI's deprecated C++ bindings need their own library).
  target_compile_definitions(palmtree_train PRIVATE PALMTREE_HAVE_MPI=1 OMPI_SKIP_MPICXX=1
                                                    MPICH_SKIP_MPICXX=1)
  target_link_libraries(palmtree_train PRIVATE MPI::MPI_C)
  message(STATUS "palmtree: data-parallel training on MPI ${MPI_C_VERSION}")
else()
  message(STATUS "palmtree: MPI off (cross build, not found, or PALMTREE_MPI=OFF): one rank only")
endif()
