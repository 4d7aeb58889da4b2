# Tests for client/, against an in-process fake PolicyService.
add_executable(client_test
  episode_test.cc
  fake_policy_server.cc
  gc_overlay_test.cc
  json_text_test.cc
  observation_builder_test.cc
  policy_client_test.cc
  response_json_test.cc
  step_summary_test.cc
)
target_link_libraries(client_test PRIVATE
  gcvla_client_lib absl::synchronization absl::time
  GTest::gtest_main GTest::gmock)
gtest_discover_tests(client_test PROPERTIES TIMEOUT 60 LABELS client)
