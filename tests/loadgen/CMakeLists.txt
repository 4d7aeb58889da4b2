# Tests for client/loadgen/: statistics and flags (no server, or a fake one)
# and a smoke test against a gcvla_server child process.
# ctest -L client runs this folder's tests (docs/TESTING.md).
set_property(DIRECTORY APPEND PROPERTY LABELS client loadgen)
add_executable(loadgen_stats_test stats_test.cc)
target_link_libraries(loadgen_stats_test PRIVATE
  gcvla_loadgen_lib GTest::gtest_main)
gtest_discover_tests(loadgen_stats_test)
# --priority and --model, against an in-process fake PolicyService.
add_executable(loadgen_request_flags_test request_flags_test.cc
  ${CMAKE_SOURCE_DIR}/tests/testing/fake_policy_server.cc)
target_link_libraries(loadgen_request_flags_test PRIVATE
  gcvla_loadgen_lib absl::synchronization absl::time GTest::gtest_main)
gtest_discover_tests(loadgen_request_flags_test PROPERTIES TIMEOUT 60)

if(NOT GCVLA_WITH_TORCH)
  return()
endif()
add_executable(loadgen_smoke_test loadgen_smoke_test.cc)
target_link_libraries(loadgen_smoke_test PRIVATE
  gcvla_loadgen_lib GTest::gtest_main)
target_compile_definitions(loadgen_smoke_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
add_dependencies(loadgen_smoke_test gcvla_server)
gtest_discover_tests(loadgen_smoke_test PROPERTIES TIMEOUT 120)
