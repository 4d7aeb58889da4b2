#!/usr/bin/env bash
# tests/sanitize/run.sh [asan|tsan|all]: the instrumented builds and their
# test runs (docs/RELIABILITY.md). Each builds everything that needs no
# libtorch with clang-14 (GCVLA_WITH_TORCH=OFF) in its own tree and runs its
# whole ctest suite; any sanitizer report fails the test it happens in.
#   asan  build-asan: ASan + UBSan (+ LeakSanitizer), clang's thread-safety
#         analysis as errors, and the libFuzzer targets, each fuzzed for
#         GCVLA_FUZZ_SECONDS (default 60) as ctest fuzz_<target>.
#   tsan  build-tsan: ThreadSanitizer, with abseil's locks made visible to
#         it (tests/sanitize/tsan_absl_sync.cc, preloaded).
# GCVLA_JOBS (default 2) sets the build and ctest parallelism.
set -euo pipefail
cd "$(dirname "$0")/../.."
mode=${1:-all}
jobs=${GCVLA_JOBS:-2}
fuzz_seconds=${GCVLA_FUZZ_SECONDS:-60}
export ASAN_SYMBOLIZER_PATH=/usr/bin/llvm-symbolizer-14
export TSAN_SYMBOLIZER_PATH=/usr/bin/llvm-symbolizer-14

# Prints how long each stage took ("sanitize: asan build 512 s"), for CI's
# stage times (docs/TESTING.md).
# Returns the command's status: the stages run inside `||` lists, where
# set -e does not stop a failing command, so every failure is passed on
# explicitly (a failed build must not leave the tests to run stale binaries).
timed() {
  local stage=$1
  shift
  local start=$SECONDS
  local status=0
  "$@" || status=$?
  echo "sanitize: $stage $((SECONDS - start)) s (exit $status)"
  return "$status"
}

configure_and_build() {
  local dir=$1
  shift
  cmake -S . -B "$dir" -G Ninja -DCMAKE_CXX_COMPILER=clang++-14 \
    -DCMAKE_BUILD_TYPE=RelWithDebInfo -DGCVLA_WITH_TORCH=OFF "$@" || return
  cmake --build "$dir" -j"$jobs"
}

run_asan() {
  timed "asan build" configure_and_build build-asan \
    -DGCVLA_SANITIZE=address,undefined -DGCVLA_FUZZERS=ON \
    -DGCVLA_FUZZ_SECONDS="$fuzz_seconds" || return
  ASAN_OPTIONS=detect_leaks=1:detect_stack_use_after_return=1:strict_string_checks=1:check_initialization_order=1 \
  LSAN_OPTIONS="suppressions=$PWD/tests/sanitize/lsan.supp" \
  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
    timed "asan tests" ctest --test-dir build-asan --output-on-failure -j"$jobs"
}

run_tsan() {
  timed "tsan build" configure_and_build build-tsan -DGCVLA_SANITIZE=thread ||
    return
  LD_PRELOAD="$PWD/build-tsan/libgcvla_tsan_absl_sync.so" \
  TSAN_OPTIONS="halt_on_error=1:second_deadlock_stack=1:suppressions=$PWD/tests/sanitize/tsan.supp" \
    timed "tsan tests" ctest --test-dir build-tsan --output-on-failure -j"$jobs"
}

case "$mode" in
  asan) run_asan ;;
  tsan) run_tsan ;;
  all)
    status=0
    run_asan || status=$?
    run_tsan || status=$?
    exit "$status"
    ;;
  *) echo "usage: $0 [asan|tsan|all]" >&2; exit 2 ;;
esac
