# Tests for client/, against an in-process fake PolicyService.
# ctest -L client runs this folder's tests (docs/TESTING.md).
set_property(DIRECTORY APPEND PROPERTY LABELS client)
add_executable(client_test
  balanced_client_test.cc
  channel_target_test.cc
  episode_test.cc
  ${CMAKE_SOURCE_DIR}/tests/testing/fake_policy_server.cc
  gc_overlay_test.cc
  json_text_test.cc
  observation_builder_test.cc
  policy_client_test.cc
  response_json_test.cc
  retry_policy_test.cc
  rtc_flags_test.cc
  step_summary_test.cc
)
target_link_libraries(client_test PRIVATE
  gcvla_client_lib absl::synchronization absl::time
  GTest::gtest_main GTest::gmock)
# The golden rule files (tests/golden/) the Python client reads too.
target_compile_definitions(client_test PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
gtest_discover_tests(client_test PROPERTIES TIMEOUT 60)

# Failover across real gcvla_server replicas (libtorch).
if(GCVLA_WITH_TORCH)
  add_executable(failover_process_test failover_process_test.cc)
  target_link_libraries(failover_process_test PRIVATE
    gcvla_client_lib gcvla_metrics GTest::gtest_main)
  target_compile_definitions(failover_process_test PRIVATE
    GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>"
    GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  add_dependencies(failover_process_test gcvla_server)
  gtest_discover_tests(failover_process_test PROPERTIES TIMEOUT 300)
endif()

# Real-time chunking through the gcvla_client binary against gcvla_server.
if(GCVLA_WITH_TORCH)
  add_executable(rtc_process_test rtc_process_test.cc)
  target_link_libraries(rtc_process_test PRIVATE
    gcvla_client_lib GTest::gtest_main GTest::gmock)
  target_compile_definitions(rtc_process_test PRIVATE
    GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>"
    GCVLA_CLIENT_BINARY="$<TARGET_FILE:gcvla_client>")
  add_dependencies(rtc_process_test gcvla_server gcvla_client)
  gtest_discover_tests(rtc_process_test PROPERTIES TIMEOUT 180)
endif()
