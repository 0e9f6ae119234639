# coprou-bench: timings of the networks (not tests: no thresholds). See bench/README.md.
add_executable(coprou-bench coprou_bench.cpp)
target_link_libraries(coprou-bench PRIVATE coprou::coprou)
# The benchmark is built for the CPU it runs on (the library itself stays generic); turn this off
# to time the portable build.
option(COPROU_BENCH_NATIVE "Build coprou-bench with -march=native" ON)
if(COPROU_BENCH_NATIVE AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(coprou-bench PRIVATE -march=native)
endif()

# coprou-memory-step: peak memory of one training step (bench/README.md).
add_executable(coprou-memory-step memory_step.cpp)
target_link_libraries(coprou-memory-step PRIVATE coprou::coprou)
if(COPROU_BENCH_NATIVE AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(coprou-memory-step PRIVATE -march=native)
endif()
