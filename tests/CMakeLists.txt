find_package(Catch2 2 REQUIRED)
include(Catch)

# One Catch2 main, compiled once; every tests/test_*.cpp becomes its own executable so that
# areas build in parallel and a failing area is easy to run alone.
add_library(coprou_catch_main STATIC catch_main.cpp)
target_link_libraries(coprou_catch_main PUBLIC Catch2::Catch2)
target_compile_definitions(coprou_catch_main PRIVATE COPROU_BINARY_DIR="${PROJECT_BINARY_DIR}")  # scratch cleanup

function(coprou_add_test name src)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE coprou::coprou coprou_catch_main)
  target_compile_definitions(${name} PRIVATE
    COPROU_SHARED_DIR="${COPROU_SHARED_DIR}"
    COPROU_BINARY_DIR="${PROJECT_BINARY_DIR}"
    COPROU_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  if(TARGET coprou_tool)
    add_dependencies(${name} coprou_tool)  # tests may run build/bin/coprou
  endif()
  # --warn NoTests: a ctest entry whose name matches no test case fails instead of passing having
  # run nothing (catch_discover_tests splits a test case name at ';', a CMake list separator, so
  # such a name once became two entries that each matched nothing). Keep ';' out of test names.
  catch_discover_tests(${name} TEST_PREFIX "${name}:" DISCOVERY_TIMEOUT 60 EXTRA_ARGS --warn NoTests
                       PROPERTIES SKIP_RETURN_CODE 77)
endfunction()

file(GLOB COPROU_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp)
# test_steady_state counts allocations by replacing malloc (coprou/testing/count_allocations.hpp),
# which AddressSanitizer's own malloc rules out: the sanitizer build (scripts/sanitize.sh) leaves
# it out rather than have it skip.
if(CMAKE_CXX_FLAGS MATCHES "sanitize=[a-z,]*(address|thread)")
  list(FILTER COPROU_TEST_SOURCES EXCLUDE REGEX "test_steady_state\\.cpp$")
endif()
foreach(src ${COPROU_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  coprou_add_test(${name} ${src})
endforeach()

# The library's tests build generic, but coprou-bench and the coprou tool build with
# -march=native, where loss/fused.hpp compiles its AVX-512 block path: test_loss_fused once more,
# built so (on a CPU without AVX-512 it tests the generic path twice).
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-march=native COPROU_CXX_HAS_MARCH_NATIVE)
if(COPROU_CXX_HAS_MARCH_NATIVE)
  coprou_add_test(test_loss_fused_native ${CMAKE_CURRENT_SOURCE_DIR}/test_loss_fused.cpp)
  target_compile_options(test_loss_fused_native PRIVATE -march=native)
endif()

# The PyTorch side of the benchmarks (bench/objective_torch.py, bench/train_step_torch.py) does the
# same work as coprou: its objective reproduces the released code's values, its training step the
# released step (parity/train-step-s7). Skipped (77) without python3-torch.
add_test(NAME torch_objective COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/test_torch_objective.sh ${COPROU_SHARED_DIR})
add_test(NAME torch_train_step
         COMMAND sh -c "/usr/bin/python3 -c 'import torch, torchvision' 2>/dev/null || { echo 'SKIP: python3-torch / python3-torchvision not installed'; exit 77; }; [ -d '${COPROU_SHARED_DIR}/parity/train-step-s7' ] || { echo 'SKIP: ${COPROU_SHARED_DIR}/parity/train-step-s7 not found'; exit 77; }; exec /usr/bin/python3 ${PROJECT_SOURCE_DIR}/bench/train_step_torch.py check-parity ${COPROU_SHARED_DIR}/parity/train-step-s7 --threads 1")
# Our PyTorch ViT-S/14 + DPT of bench/vit_torch.py reproduces parity/depthnet-vits-s5 (float32
# to 1e-4, float64 tightly), so the ViT benchmarks time the same network. Skipped (77) without torch.
add_test(NAME torch_vit
         COMMAND sh -c "/usr/bin/python3 -c 'import torch, torchvision' 2>/dev/null || { echo 'SKIP: python3-torch / python3-torchvision not installed'; exit 77; }; [ -d '${COPROU_SHARED_DIR}/parity/depthnet-vits-s5' ] || { echo 'SKIP: ${COPROU_SHARED_DIR}/parity/depthnet-vits-s5 not found'; exit 77; }; exec /usr/bin/python3 ${PROJECT_SOURCE_DIR}/bench/vit_torch.py check-parity ${COPROU_SHARED_DIR}/parity/depthnet-vits-s5 --threads 1")
add_test(NAME convert_checkpoint
         COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/test_convert_checkpoint.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(torch_objective torch_train_step torch_vit convert_checkpoint PROPERTIES SKIP_RETURN_CODE 77)
