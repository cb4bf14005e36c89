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
if(MATIO_FOUND)
  target_compile_definitions(palmtree_train PRIVATE PALMTREE_HAVE_MATIO=1)
  target_link_libraries(palmtree_train PRIVATE PkgConfig::MATIO)
  message(STATUS "palmtree: NYU .mat reader with libmatio ${MATIO_VERSION}")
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
