cmake_minimum_required(VERSION 3.16)
project(coprou VERSION 0.1.0 LANGUAGES CXX)

option(COPROU_BUILD_TESTS "Build the Catch2 test suite" ON)
option(COPROU_BUILD_EXAMPLES "Build the coprou command-line tool" ON)
option(COPROU_BUILD_BENCHMARKS "Build coprou-bench" ON)
option(COPROU_INSTALL "Generate install rules" ON)
option(COPROU_USE_BLAS "Let Eigen hand large products to an installed BLAS (EIGEN_USE_BLAS)" OFF)
option(COPROU_FP_CONTRACT_OFF "Build this project's programs with -ffp-contract=off (bytes independent of inlining)" ON)
set(COPROU_SHARED_DIR "${PROJECT_SOURCE_DIR}/../shared" CACHE PATH
    "Folder with the read-only parity and KITTI reference data")

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
# g++ fuses a·b + c into an FMA wherever inlining brings the two together (-ffp-contract=fast,
# its default), so an edit elsewhere in a translation unit could change a result's rounding: two
# builds of the same arithmetic trained different weights (bench/README.md, 2026-12-21,
# seventh). Off, the project's programs round as the source is written (the explicit FMA
# intrinsics of the AVX-512 paths and Eigen's kernels stay). Applies to the tool, tests and
# benchmarks only: programs that include the headers choose for themselves (docs/conventions.md).
if(COPROU_FP_CONTRACT_OFF AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  add_compile_options(-ffp-contract=off)
  add_compile_definitions(COPROU_FP_CONTRACT_OFF)  # tests/test_loss_fused.cpp checks it holds
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenMP)
find_package(nlohmann_json 3 REQUIRED)

add_library(coprou INTERFACE)
add_library(coprou::coprou ALIAS coprou)
target_include_directories(coprou INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:include>)
target_compile_features(coprou INTERFACE cxx_std_17)
target_link_libraries(coprou INTERFACE Eigen3::Eigen nlohmann_json::nlohmann_json)
if(OpenMP_CXX_FOUND)
  target_link_libraries(coprou INTERFACE OpenMP::OpenMP_CXX)
endif()
if(COPROU_USE_BLAS)
  find_package(BLAS REQUIRED)
  target_compile_definitions(coprou INTERFACE EIGEN_USE_BLAS)
  target_link_libraries(coprou INTERFACE ${BLAS_LIBRARIES})
endif()

# stb (Debian's libstb-dev): header-only, compiled once in our own translation unit.
find_path(COPROU_STB_INCLUDE_DIR stb/stb_image.h)

if(COPROU_BUILD_TESTS)
  enable_testing()
endif()
if(COPROU_BUILD_EXAMPLES)
  add_subdirectory(examples/coprou)
  add_subdirectory(examples/custom_loss)
  add_executable(readme_example examples/readme_example.cpp)
  target_link_libraries(readme_example PRIVATE coprou::coprou)
  if(COPROU_BUILD_TESTS)
    add_test(NAME example_custom_loss COMMAND custom_loss)
    add_test(NAME example_custom_loss_plant_bug
             COMMAND sh ${PROJECT_SOURCE_DIR}/tests/test_custom_loss_plant_bug.sh $<TARGET_FILE:custom_loss>)
    add_test(NAME example_readme COMMAND readme_example
             ${COPROU_SHARED_DIR}/parity/loss-coprou-official-s1/inputs)
    set_tests_properties(example_readme PROPERTIES SKIP_RETURN_CODE 77)
    if(COPROU_INSTALL)
      add_test(NAME example_custom_loss_installed
               COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/check_install.sh ${PROJECT_BINARY_DIR})
    endif()
  endif()
endif()
if(COPROU_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(COPROU_BUILD_BENCHMARKS AND EXISTS ${PROJECT_SOURCE_DIR}/bench/CMakeLists.txt)
  add_subdirectory(bench)
endif()

if(COPROU_INSTALL)
  include(GNUInstallDirs)
  install(DIRECTORY include/coprou DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(TARGETS coprou EXPORT coprouTargets)
  install(EXPORT coprouTargets NAMESPACE coprou:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/coprou)
  include(CMakePackageConfigHelpers)
  configure_package_config_file(cmake/coprouConfig.cmake.in ${PROJECT_BINARY_DIR}/coprouConfig.cmake
                                INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/coprou)
  write_basic_package_version_file(${PROJECT_BINARY_DIR}/coprouConfigVersion.cmake COMPATIBILITY SameMinorVersion)
  install(FILES ${PROJECT_BINARY_DIR}/coprouConfig.cmake ${PROJECT_BINARY_DIR}/coprouConfigVersion.cmake
          DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/coprou)
  if(TARGET coprou_tool)
    install(TARGETS coprou_tool RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
  endif()
endif()
