# Benchmarks print figures side by side with their peers, as medians of several runs.
# Each bench_<name>.cpp becomes an executable; peers that need optional packages are
# configured in their own blocks below and skipped with a message when absent.
file(GLOB PALMTREE_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
foreach(src ${PALMTREE_BENCH_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE palmtree_platform)
endforeach()
