# Instrumented builds (tests/sanitize/run.sh, docs/RELIABILITY.md).
#
#   GCVLA_SANITIZE=address,undefined | thread   every target compiled and
#       linked with those sanitizers; a report fails the process.
#   GCVLA_FUZZERS=ON   the libFuzzer targets of tests/fuzz (clang only);
#       everything else gets the coverage instrumentation they steer by.
#
# Under clang, the thread-safety analysis is on and its findings are errors:
# GCC ignores ABSL_GUARDED_BY and friends, so only a clang build checks them.
set(GCVLA_SANITIZE "" CACHE STRING
    "Sanitizers to build with: empty, address,undefined or thread")
option(GCVLA_FUZZERS "Build the libFuzzer targets of tests/fuzz (clang)" OFF)

set(_gcvla_clang OFF)
if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  set(_gcvla_clang ON)
  add_compile_options(-Wthread-safety -Werror=thread-safety)
endif()

if(GCVLA_SANITIZE)
  if(NOT GCVLA_SANITIZE MATCHES "^(address,undefined|thread)$")
    message(FATAL_ERROR "GCVLA_SANITIZE must be empty, address,undefined or "
                        "thread, got '${GCVLA_SANITIZE}'")
  endif()
  if(NOT _gcvla_clang)
    message(FATAL_ERROR "GCVLA_SANITIZE needs clang (CMAKE_CXX_COMPILER=clang++-14)")
  endif()
  set(_gcvla_sanitize_flags
    -fsanitize=${GCVLA_SANITIZE} -fno-sanitize-recover=all
    -fno-omit-frame-pointer -g)
  add_compile_options(${_gcvla_sanitize_flags})
  add_link_options(${_gcvla_sanitize_flags})
endif()

if(GCVLA_FUZZERS)
  if(NOT _gcvla_clang)
    message(FATAL_ERROR "GCVLA_FUZZERS needs clang (CMAKE_CXX_COMPILER=clang++-14)")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()

# TSan: Debian's libabsl is not instrumented; tests/sanitize/tsan_absl_sync.cc
# (preloaded by tests/sanitize/run.sh) reports its locks to TSan.
if(GCVLA_SANITIZE STREQUAL "thread")
  add_library(gcvla_tsan_absl_sync SHARED tests/sanitize/tsan_absl_sync.cc)
  target_link_libraries(gcvla_tsan_absl_sync PRIVATE
    absl::synchronization ${CMAKE_DL_LIBS})
  # Not instrumented itself: it is preloaded into every process the tests
  # start, TSan or not (tsan_absl_sync.cc).
  target_compile_options(gcvla_tsan_absl_sync PRIVATE -fno-sanitize=thread)
  target_link_options(gcvla_tsan_absl_sync PRIVATE -fno-sanitize=thread)
endif()
