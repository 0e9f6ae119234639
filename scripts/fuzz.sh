#!/usr/bin/env bash
# libFuzzer on every reader of outside input (tests/fuzz/fuzz_<parser>.cpp), with AddressSanitizer
# and UBSan, built by clang++ directly (no CMake: one file a harness, rebuilt when it or a header it
# includes changed) into its own folder, never part of scripts/test.sh's build.
#   usage: scripts/fuzz.sh [--seconds N] [--runs R --seed S] [--jobs J] [--build-dir DIR] [parser...]
#   parsers: image png16 npy safetensors pose_file times calib config (default: all)
# Each harness runs N seconds (default 20) from its seed corpus tests/fuzz/corpus/<parser>/, which it
# only reads; the inputs it finds go to DIR/corpus/<parser>/ (kept between runs). --runs R --seed S
# instead runs R inputs a harness from libFuzzer's seed S (capped at 600 s): the same inputs on every
# machine, so a run that passed here passes in CI (.ci/run uses this; exploring is --seconds' job). --jobs J runs J
# fuzzing processes per harness. Printed per harness: executions, executions per second, corpus size.
# A crash, a sanitizer report, an exception other than coprou::Error, a timeout (-timeout, 10 s an
# input) or running out of memory (-rss_limit_mb) fails the script; the input is kept as
# DIR/findings/<parser>/crash-* (or timeout-*, oom-*) and printed. Rerun one with
#   DIR/fuzz_<parser> DIR/findings/<parser>/crash-…
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_EACH=20
RUNS=0
SEED=0
JOBS=1
BUILD_DIR=build-fuzz
PARSERS=()
ALL=(image png16 npy safetensors pose_file times calib config)
while [ $# -gt 0 ]; do
  case "$1" in
    --seconds) SECONDS_EACH="$2"; shift 2 ;;
    --jobs) JOBS="$2"; shift 2 ;;
    --runs) RUNS="$2"; shift 2 ;;
    --seed) SEED="$2"; shift 2 ;;
    --build-dir) BUILD_DIR="$2"; shift 2 ;;
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    -*) echo "fuzz: unknown option '$1'" >&2; exit 2 ;;
    *) PARSERS+=("$1"); shift ;;
  esac
done
[ "${#PARSERS[@]}" -eq 0 ] && PARSERS=("${ALL[@]}")
for p in "${PARSERS[@]}"; do
  [ -f "tests/fuzz/fuzz_$p.cpp" ] || { echo "fuzz: no harness tests/fuzz/fuzz_$p.cpp (parsers: ${ALL[*]})" >&2; exit 2; }
done
[[ "$SECONDS_EACH" =~ ^[1-9][0-9]*$ ]] || { echo "fuzz: --seconds needs a positive integer, got '$SECONDS_EACH'" >&2; exit 2; }
[[ "$JOBS" =~ ^[1-9][0-9]*$ ]] || { echo "fuzz: --jobs needs a positive integer, got '$JOBS'" >&2; exit 2; }
[[ "$RUNS" =~ ^[0-9]+$ ]] || { echo "fuzz: --runs needs a non-negative integer, got '$RUNS'" >&2; exit 2; }
[[ "$SEED" =~ ^[0-9]+$ ]] || { echo "fuzz: --seed needs a non-negative integer, got '$SEED'" >&2; exit 2; }
if [ "$RUNS" -gt 0 ]; then
  [ "$SEED" -gt 0 ] || { echo "fuzz: --runs needs --seed S (S > 0) so that every machine runs the same inputs" >&2; exit 2; }
  [ "$JOBS" = 1 ] || { echo "fuzz: --runs runs one process a harness (no --jobs)" >&2; exit 2; }
fi

bash scripts/install_deps.sh clang libclang-rt-14-dev
CXX="${FUZZ_CXX:-clang++}"
# tests/fuzz/ignorelist.txt: the few checks left out inside third-party code, each with its reason
FLAGS=(-std=c++17 -O1 -g -fno-omit-frame-pointer -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all
       -fsanitize-ignorelist=tests/fuzz/ignorelist.txt -Iinclude -I/usr/include/eigen3)
mkdir -p "$BUILD_DIR"
ROOT="$PWD"
BUILD_DIR="$(cd "$BUILD_DIR" && pwd)"

# Rebuilds fuzz_<parser> when it is missing or older than a file its .d dependency list names.
build() {
  local p="$1" bin="$BUILD_DIR/fuzz_$1" dep="$BUILD_DIR/fuzz_$1.d"
  if [ -x "$bin" ] && [ -f "$dep" ]; then
    local stale=0 f
    for f in tests/fuzz/ignorelist.txt $(sed -e 's/^[^:]*://' -e 's/\\$//' "$dep"); do
      [ "$f" -nt "$bin" ] && { stale=1; break; }
    done
    [ "$stale" = 0 ] && return 0
  fi
  echo "fuzz: building fuzz_$p"
  "$CXX" "${FLAGS[@]}" -MMD -MF "$dep" "tests/fuzz/fuzz_$p.cpp" -o "$bin"
}

status=0
summary=()
for p in "${PARSERS[@]}"; do
  build "$p"
  corpus="$BUILD_DIR/corpus/$p" findings="$BUILD_DIR/findings/$p" log="$BUILD_DIR/fuzz_$p.log"
  mkdir -p "$corpus" "$findings"
  rm -f "$findings"/fuzz-*.log
  touch "$BUILD_DIR/.start"
  args=(-timeout=10 -rss_limit_mb=2560 -print_final_stats=1 -artifact_prefix="$findings/")
  if [ "$RUNS" -gt 0 ]; then
    # the same inputs everywhere: a fixed seed, a fixed count, and an empty corpus of our own
    rm -rf "$corpus" && mkdir -p "$corpus"
    args+=(-runs="$RUNS" -seed="$SEED" -max_total_time=600)
  else
    args+=(-max_total_time="$SECONDS_EACH")
  fi
  [ "$JOBS" -gt 1 ] && args+=(-jobs="$JOBS" -workers="$JOBS")
  rc=0
  # abort_on_error / halt_on_error: a sanitizer report is a crash, which libFuzzer keeps. New inputs
  # go to the first corpus folder (ours); the seeds are only read. With -jobs, libFuzzer writes each
  # process's log as fuzz-<n>.log in the working folder: the findings folder.
  (cd "$findings" && ASAN_OPTIONS="abort_on_error=1:detect_leaks=1" \
     UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:abort_on_error=1" \
     "$BUILD_DIR/fuzz_$p" "${args[@]}" "$corpus" "$ROOT/tests/fuzz/corpus/$p") >"$log" 2>&1 || rc=$?
  logs=("$log")
  if [ "$JOBS" -gt 1 ]; then logs=("$findings"/fuzz-*.log); cat "${logs[@]}" >>"$log" 2>/dev/null || true; fi
  # the last stat:: line of each process (a crash prints them twice); with several jobs, added up
  final_stat() { awk -v key="stat::$1:" '$1 == key {last[FILENAME] = $2} END {for (f in last) n += last[f]; print n + 0}' "${logs[@]}"; }
  execs=$(final_stat number_of_executed_units)
  rate=$(final_stat average_exec_per_sec)
  size=$(find "$corpus" -type f | wc -l)
  new_findings=$(find "$findings" -type f -newer "$BUILD_DIR/.start" \( -name 'crash-*' -o -name 'timeout-*' \
                   -o -name 'oom-*' -o -name 'leak-*' -o -name 'slow-unit-*' \) -printf '%f ')
  line=$(printf '%-12s %10s execs %8s exec/s  corpus %5s' "$p" "$execs" "$rate" "$size")
  if [ "$rc" -ne 0 ] || [ -n "$new_findings" ]; then
    status=1
    line="$line  FAILED (exit $rc; kept in $findings: ${new_findings:-none}; log $log)"
    echo "fuzz: fuzz_$p failed; the end of its log:" >&2
    tail -n 40 "$log" >&2
  fi
  echo "$line"
  summary+=("$line")
done
if [ "$RUNS" -gt 0 ]; then echo "fuzz: $RUNS inputs a harness from seed $SEED:"; else echo "fuzz: $SECONDS_EACH s a harness, $JOBS job(s):"; fi
printf '  %s\n' "${summary[@]}"
exit "$status"
