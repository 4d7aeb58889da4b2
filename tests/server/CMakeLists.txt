# Tests for server/.

# Torch-free request path (gcvla_server_core); they read the shipped tiny
# config from the source tree.
foreach(test_name
    episode_state_codec_test
    image_preprocessor_test
    request_decoder_test
    response_encoder_test
    model_info_test
    proto_enums_test)
  add_executable(${test_name} ${test_name}.cc)
  target_link_libraries(${test_name} PRIVATE
    gcvla_server_core GTest::gtest_main GTest::gmock)
  target_compile_definitions(${test_name} PRIVATE
    GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  gtest_discover_tests(${test_name})
endforeach()

# ---- Service and integration tests (below) ---------------------------------
# The error-log limiter of PolicyService (header-only).
add_executable(log_rate_limiter_test log_rate_limiter_test.cc)
target_link_libraries(log_rate_limiter_test PRIVATE
  absl::time GTest::gtest_main)
gtest_discover_tests(log_rate_limiter_test)

# The service on a FakePolicyModel: these link no libtorch.
foreach(test_name policy_server_test observability_test)
  add_executable(${test_name} ${test_name}.cc)
  target_link_libraries(${test_name} PRIVATE
    gcvla_serving gcvla_fake_model GTest::gtest_main GTest::gmock)
  target_compile_definitions(${test_name} PRIVATE
    GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  gtest_discover_tests(${test_name} PROPERTIES TIMEOUT 120)
endforeach()

add_executable(server_process_test server_process_test.cc)
target_link_libraries(server_process_test PRIVATE
  gcvla_proto gRPC::grpc++ GTest::gtest_main)
target_compile_definitions(server_process_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
add_dependencies(server_process_test gcvla_server)
gtest_discover_tests(server_process_test PROPERTIES TIMEOUT 120)


# /metrics against the real Prometheus tools (Debian's `prometheus` package,
# installed by deploy/install-deps.sh); a missing tool fails the test.
foreach(mode promtool prometheus)
  add_test(NAME metrics_${mode}_test
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/prometheus_test.py
      ${mode} $<TARGET_FILE:gcvla_server> $<TARGET_FILE:gcvla_client>
      /usr/bin/${mode})
  set_tests_properties(metrics_${mode}_test PROPERTIES TIMEOUT 180)
endforeach()
