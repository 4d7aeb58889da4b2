include(GoogleTest)

# Kernel re-runs: results that depend on which OpenBLAS kernel runs (rows of
# one batched GEMM, C++ vs Python) must hold on every CPU, so the model,
# policy, batching and parity suites run again with OpenBLAS forced to each
# kernel below, whatever this host would pick. A kernel the CPU cannot run
# is reported as skipped (tests/testing/with_openblas_kernel.sh).
set(GCVLA_OPENBLAS_KERNELS Haswell SkylakeX Zen CACHE STRING
    "OpenBLAS kernels the kernel-sensitive suites are re-run under")
# LABELS: more labels beside openblas_kernel (the folder's labels come
# from the directory the re-runs are added in).
function(gcvla_add_kernel_reruns name)
  cmake_parse_arguments(ARG "" "TIMEOUT" "COMMAND;ENVIRONMENT;LABELS" ${ARGN})
  foreach(kernel ${GCVLA_OPENBLAS_KERNELS})
    add_test(NAME ${name}@${kernel}
      COMMAND ${CMAKE_SOURCE_DIR}/tests/testing/with_openblas_kernel.sh
              ${kernel} ${ARG_COMMAND})
    set_tests_properties(${name}@${kernel} PROPERTIES
      SKIP_RETURN_CODE 77 LABELS "openblas_kernel;${ARG_LABELS}"
      TIMEOUT ${ARG_TIMEOUT}
      ENVIRONMENT "${ARG_ENVIRONMENT}")
  endforeach()
endfunction()

# gtest_discover_tests runs each test binary at build time to list its
# tests, with a 5 s limit by default; on a loaded 2-core machine a binary
# that loads libtorch took longer and failed the build. Every call below
# gets 120 s (a DISCOVERY_TIMEOUT given at the call still wins).
function(gtest_discover_tests target)
  _gtest_discover_tests(${target} DISCOVERY_TIMEOUT 120 ${ARGN})
endfunction()

# Labels: each folder below labels its tests with the folder's name
# (ctest -L server, -L client, ...); the instrumented trees of
# tests/sanitize/run.sh add `sanitize` to every test (docs/TESTING.md).
if(GCVLA_SANITIZE)
  set_property(DIRECTORY APPEND PROPERTY LABELS sanitize)
endif()

# A scriptable PolicyModel for the server tests (torch-free).
add_library(gcvla_fake_model STATIC testing/fake_policy_model.cc)
target_link_libraries(gcvla_fake_model PUBLIC
  gcvla_package absl::synchronization absl::time)

# With GCVLA_WITH_TORCH=OFF, the directories below build and run only what
# needs no libtorch (and so no gcvla_server binary).
add_subdirectory(proto)
add_subdirectory(models)
add_subdirectory(scheduler)
add_subdirectory(server)
add_subdirectory(metrics)
add_subdirectory(client)
add_subdirectory(loadgen)
if(GCVLA_WITH_TORCH)
  add_subdirectory(docs)  # needs no build; run once, in the main tree
  add_subdirectory(sim)
  add_subdirectory(bench)
  add_subdirectory(python)
  add_subdirectory(deploy)
endif()
if(GCVLA_FUZZERS)
  add_subdirectory(fuzz)
endif()
