# Benchmarks print figures side by side with their peers, as medians of several runs.
# Each bench_<name>.cpp becomes an executable; peers that need optional packages are
# configured in their own blocks below and skipped with a message when absent.
find_package(CLI11 REQUIRED)
file(GLOB PALMTREE_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
foreach(src ${PALMTREE_BENCH_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE palmtree_platform CLI11::CLI11)
endforeach()

# --- bench_normals peers (benchmark only; never linked into the runtime) ---------------------
# PCL IntegralImageNormalEstimation and OpenCV rgbd::RgbdNormals. Debian's PCL config needs
# MPI's C component looked up first (the project already enables C). Each peer is compiled in
# only when found (PALMTREE_BENCH_HAVE_PCL / _OPENCV); otherwise bench_normals prints
# "peer X skipped: not installed".
if(TARGET bench_normals)
  find_package(MPI QUIET COMPONENTS C)
  find_package(PCL 1.10 QUIET COMPONENTS common features)
  if(PCL_FOUND)
    target_include_directories(bench_normals SYSTEM PRIVATE ${PCL_INCLUDE_DIRS})
    target_link_libraries(bench_normals PRIVATE ${PCL_LIBRARIES})
    target_compile_definitions(bench_normals PRIVATE PALMTREE_BENCH_HAVE_PCL=1)
    message(STATUS "bench_normals: PCL ${PCL_VERSION} peer enabled")
  else()
    message(STATUS "bench_normals: PCL not found, peer skipped")
  endif()
  find_package(OpenCV QUIET COMPONENTS core rgbd)
  if(OpenCV_FOUND)
    target_include_directories(bench_normals SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
    target_link_libraries(bench_normals PRIVATE ${OpenCV_LIBS})
    target_compile_definitions(bench_normals PRIVATE PALMTREE_BENCH_HAVE_OPENCV=1)
    message(STATUS "bench_normals: OpenCV ${OpenCV_VERSION} rgbd peer enabled")
  else()
    message(STATUS "bench_normals: OpenCV (with the rgbd contrib module) not found, peer skipped")
  endif()
endif()

# --- bench_real: the labelled real frame and the published predictions for it (tests/data) ---
if(TARGET bench_real)
  target_compile_definitions(bench_real PRIVATE PALMTREE_TEST_DATA_DIR="${PALMTREE_TEST_DATA_DIR}"
                                                PALMTREE_MODELS_DIR="${PALMTREE_MODELS_DIR}")
endif()
