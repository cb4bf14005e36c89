# A program outside the palmtree tree that uses the installed package.
cmake_minimum_required(VERSION 3.25)
project(palmtree_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(palmtree 0.1 REQUIRED)
add_executable(consumer consumer.cpp)
target_link_libraries(consumer PRIVATE palmtree::runtime)
