#!/usr/bin/env bash
# The test suite under AddressSanitizer + UndefinedBehaviorSanitizer: a separate build folder
# (default build-asan), -O1 -g1 with Eigen's own assertions on (no NDEBUG), every sanitizer error
# fatal (-fno-sanitize-recover=all).
#   usage: scripts/sanitize.sh [--parsers] [build-dir]   (JOBS, COPROU_SHARED_DIR as for test.sh)
#
# --parsers: only the test files of the readers of outside input and the code right behind them
#   (test_malformed, test_safetensors, test_core, test_geometry, test_train_data, test_eval), built
#   without the coprou tool, so the `coprou eval` CLI cases are left out: a quick check while
#   working on a reader.
# Without --parsers (what .ci/run runs): every test, with the instrumented coprou tool that the CLI tests run, except
#   example_custom_loss_installed (it builds a second project with its own flags; it tests the
#   install rules, not memory) and torch_objective / torch_train_step (Python: nothing of ours is
#   instrumented there).
#
# A sanitizer report goes to a file under [build-dir]/sanitizer-logs/ (printed at the end); the run
# fails when any such file exists, even where a test expected its subprocess to fail, or threw the
# subprocess's stderr away.
set -euo pipefail
cd "$(dirname "$0")/.."
PARSERS=0
if [ "${1:-}" = "--parsers" ]; then
  PARSERS=1
  shift
fi
BUILD_DIR="${1:-build-asan}"
JOBS="${JOBS:-$(nproc)}"

bash scripts/install_deps.sh

# -fno-sanitize=shift-base: stb_image_write's JPEG writer (Debian's header, used by
# `coprou synth --layout nuscenes`) shifts a negative int left (stbiw__jpg_writeBits), undefined
# before C++20 and two's-complement arithmetic on every GCC target; GCC has no per-file ignore
# list, so only that check is off, everywhere (shifts past the width, shift-exponent, stay on).
SAN="-fsanitize=address,undefined -fno-sanitize=shift-base -fno-sanitize-recover=all -fno-omit-frame-pointer"
SHARED_ARG=()
[ -n "${COPROU_SHARED_DIR:-}" ] && SHARED_ARG=("-DCOPROU_SHARED_DIR=${COPROU_SHARED_DIR}")
PARSER_TESTS=(test_malformed test_safetensors test_core test_geometry test_train_data test_eval)
if [ "$PARSERS" = 1 ]; then
  EXAMPLES=OFF
  TARGETS=(--target "${PARSER_TESTS[@]}")
  SELECT=(-R "^($(IFS='|'; echo "${PARSER_TESTS[*]}")):" -E '^test_eval:coprou eval')
else
  EXAMPLES=ON
  TARGETS=()
  SELECT=(-E '^(example_custom_loss_installed|torch_objective|torch_train_step)$')
fi

build_start=$(date +%s)
# -g1: line tables only, enough for the reports' stack traces, and a faster build than -g
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG="-O1 -g1" \
  -DCMAKE_CXX_FLAGS="$SAN" -DCMAKE_EXE_LINKER_FLAGS="$SAN" \
  -DCOPROU_BUILD_BENCHMARKS=OFF -DCOPROU_BUILD_EXAMPLES="$EXAMPLES" "${SHARED_ARG[@]}"
cmake --build "$BUILD_DIR" -j "$JOBS" "${TARGETS[@]}"
build_end=$(date +%s)

cd "$BUILD_DIR"
LOGS="$PWD/sanitizer-logs"
rm -rf "$LOGS"
mkdir -p "$LOGS"
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:log_path=$LOGS/asan"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:log_path=$LOGS/ubsan"
status=0
OMP_NUM_THREADS="${OMP_NUM_THREADS:-2}" ctest --output-on-failure -j "$JOBS" --output-junit ctest-junit.xml \
  "${SELECT[@]}" || status=$?
test_end=$(date +%s)

if [ -n "$(ls -A "$LOGS")" ]; then
  echo "sanitize: sanitizer reports:" >&2
  for f in "$LOGS"/*; do
    echo "==> $f" >&2
    cat "$f" >&2
  done
  status=1
fi
echo "sanitize: build $((build_end - build_start)) s, tests $((test_end - build_end)) s"
exit "$status"
