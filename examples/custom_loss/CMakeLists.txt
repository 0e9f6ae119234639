# A standalone project: a user's own loss term, gradient-checked with coprou::testing.
# Inside the coprou tree it is built as part of the examples; on its own it finds an installed
# coprou:  cmake -S examples/custom_loss -B build-custom -DCMAKE_PREFIX_PATH=<coprou prefix>
cmake_minimum_required(VERSION 3.16)
project(coprou_custom_loss LANGUAGES CXX)
if(NOT TARGET coprou::coprou)
  find_package(coprou REQUIRED)
endif()
add_executable(custom_loss main.cpp)
target_compile_features(custom_loss PRIVATE cxx_std_17)
target_link_libraries(custom_loss PRIVATE coprou::coprou)
