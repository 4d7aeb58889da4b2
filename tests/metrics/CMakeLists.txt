# Tests for metrics/, the generic metrics library (no torch, no gRPC).
# ctest -L metrics runs this folder's tests (docs/TESTING.md).
set_property(DIRECTORY APPEND PROPERTY LABELS metrics)
foreach(test_name metrics_test builder_test text_format_test
    metrics_http_server_test)
  add_executable(${test_name} ${test_name}.cc)
  target_link_libraries(${test_name} PRIVATE gcvla_metrics GTest::gtest_main)
  gtest_discover_tests(${test_name})
endforeach()
