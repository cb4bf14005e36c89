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
