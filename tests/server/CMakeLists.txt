# Tests for server/.
# ctest -L server runs this folder's tests (docs/TESTING.md).
set_property(DIRECTORY APPEND PROPERTY LABELS server)

# Torch-free request path (gcvla_server_core); they read the shipped tiny
# config from the source tree.
foreach(test_name
    auth_tokens_test
    episode_state_codec_test
    episode_state_keys_test
    image_preprocessor_test
    log_text_test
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

# The openpi websocket front door and its codec (label openpi too).
add_subdirectory(openpi)

# ---- Service and integration tests (below) ---------------------------------
# The error-log limiters of PolicyService (header-only).
add_executable(log_rate_limiter_test log_rate_limiter_test.cc)
target_link_libraries(log_rate_limiter_test PRIVATE
  absl::time absl::synchronization absl::flat_hash_map absl::strings
  absl::statusor GTest::gtest_main)
gtest_discover_tests(log_rate_limiter_test)

# The idle timer of StreamActions streams, on gRPC's alarms.
add_executable(stream_idle_timer_test stream_idle_timer_test.cc)
target_link_libraries(stream_idle_timer_test PRIVATE
  gcvla_serving GTest::gtest_main)
gtest_discover_tests(stream_idle_timer_test PROPERTIES TIMEOUT 120)

# The maintenance thread alone, on a scripted reload.
add_executable(model_maintenance_test model_maintenance_test.cc)
target_link_libraries(model_maintenance_test PRIVATE
  gcvla_serving GTest::gtest_main GTest::gmock)
gtest_discover_tests(model_maintenance_test PROPERTIES TIMEOUT 120)

# The service on a FakePolicyModel: these link no libtorch.
foreach(test_name policy_server_test observability_test model_runner_test
    model_repository_serving_test model_table_test
    model_batching_test scheduling_test rollout_log_test
    outcome_admission_test)
  add_executable(${test_name} ${test_name}.cc)
  target_link_libraries(${test_name} PRIVATE
    gcvla_serving gcvla_fake_model GTest::gtest_main GTest::gmock)
  target_compile_definitions(${test_name} PRIVATE
    GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  gtest_discover_tests(${test_name} PROPERTIES TIMEOUT 120)
endforeach()
# The drain test checks that every refusal is one the C++ client retries.
target_link_libraries(policy_server_test PRIVATE gcvla_client_lib)

# TLS, mTLS and bearer tokens through the wire, with the C++ client and
# certificates that openssl makes at test time.
add_executable(secure_server_test secure_server_test.cc)
target_link_libraries(secure_server_test PRIVATE
  gcvla_serving gcvla_fake_model gcvla_client_lib GTest::gtest_main
  GTest::gmock)
target_compile_definitions(secure_server_test PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
gtest_discover_tests(secure_server_test PROPERTIES TIMEOUT 120)

# The real binary (libtorch) from here on.
if(NOT GCVLA_WITH_TORCH)
  return()
endif()

add_executable(server_process_test server_process_test.cc)
target_link_libraries(server_process_test PRIVATE
  gcvla_proto gRPC::grpc++ GTest::gtest_main)
target_compile_definitions(server_process_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
add_dependencies(server_process_test gcvla_server)
gtest_discover_tests(server_process_test PROPERTIES TIMEOUT 120)

# Edited episode states, a 1 MiB episode id, a 200 MB POST to the metrics
# port (issue 12 items 2, 6, 7), against the real binary.
add_executable(untrusted_client_process_test untrusted_client_process_test.cc)
target_link_libraries(untrusted_client_process_test PRIVATE
  gcvla_proto gRPC::grpc++ OpenSSL::Crypto GTest::gtest_main GTest::gmock)
target_compile_definitions(untrusted_client_process_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
add_dependencies(untrusted_client_process_test gcvla_server)
gtest_discover_tests(untrusted_client_process_test PROPERTIES TIMEOUT 120)

# The hostile-input findings of issue 12, against the real binary.
add_executable(hostile_input_test hostile_input_test.cc)
target_link_libraries(hostile_input_test PRIVATE
  gcvla_proto gRPC::grpc++ ${OpenCV_LIBS} GTest::gtest_main GTest::gmock)
target_include_directories(hostile_input_test PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(hostile_input_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
add_dependencies(hostile_input_test gcvla_server)
gtest_discover_tests(hostile_input_test PROPERTIES TIMEOUT 120)


# Issue 27: a HIGH client under a NORMAL flood is never refused (the real
# binary; ctest -L scheduling).
add_executable(priority_flood_process_test priority_flood_process_test.cc)
target_link_libraries(priority_flood_process_test PRIVATE
  gcvla_proto gRPC::grpc++ absl::synchronization absl::time GTest::gtest_main)
target_compile_definitions(priority_flood_process_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
add_dependencies(priority_flood_process_test gcvla_server)
gtest_discover_tests(priority_flood_process_test
  PROPERTIES TIMEOUT 90 LABELS scheduling)

# Issue 28 item 1: the side port under an unterminated 64 MiB request line
# and 16 trickling sockets.
add_executable(metrics_port_process_test metrics_port_process_test.cc)
target_link_libraries(metrics_port_process_test PRIVATE
  gcvla_proto gRPC::grpc++ GTest::gtest_main GTest::gmock)
target_compile_definitions(metrics_port_process_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
add_dependencies(metrics_port_process_test gcvla_server)
gtest_discover_tests(metrics_port_process_test PROPERTIES TIMEOUT 120)

# Issue 28 item 4: hostile files published into a model repository.
add_executable(repository_files_process_test repository_files_process_test.cc)
target_link_libraries(repository_files_process_test PRIVATE
  gcvla_proto gcvla_package gRPC::grpc++ GTest::gtest_main GTest::gmock)
target_compile_definitions(repository_files_process_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>"
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
add_dependencies(repository_files_process_test gcvla_server)
gtest_discover_tests(repository_files_process_test PROPERTIES TIMEOUT 180)

# Issue 28 item 3: 4 MiB requests of two million empty images without a
# token, and idle streams that each got a 3.9 MiB message answered.
add_executable(transport_memory_process_test transport_memory_process_test.cc)
target_link_libraries(transport_memory_process_test PRIVATE
  gcvla_proto gcvla_client_lib gRPC::grpc++ absl::synchronization
  GTest::gtest_main GTest::gmock)
target_compile_definitions(transport_memory_process_test PRIVATE
  GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
add_dependencies(transport_memory_process_test gcvla_server)
gtest_discover_tests(transport_memory_process_test PROPERTIES TIMEOUT 120)

# /metrics against the real Prometheus tools (Debian's `prometheus` package,
# installed by deploy/install-deps.sh); a missing tool fails the test.
foreach(mode promtool prometheus)
  add_test(NAME metrics_${mode}_test
    COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/prometheus_test.py
      ${mode} $<TARGET_FILE:gcvla_server> $<TARGET_FILE:gcvla_client>
      /usr/bin/${mode})
  set_tests_properties(metrics_${mode}_test PROPERTIES TIMEOUT 180
    LABELS metrics)
endforeach()
