# Tests for server/openpi/ (ctest -L openpi).
set_property(DIRECTORY APPEND PROPERTY LABELS openpi)

add_executable(openpi_codec_test openpi_codec_test.cc)
target_link_libraries(openpi_codec_test PRIVATE
  gcvla_openpi_codec gcvla_server_core GTest::gtest_main GTest::gmock)
target_compile_definitions(openpi_codec_test PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
gtest_discover_tests(openpi_codec_test)

# The front door in process: PolicyServer on a FakePolicyModel, a Beast
# websocket client, and a gRPC client to compare with.
add_executable(openpi_front_door_test openpi_front_door_test.cc)
target_link_libraries(openpi_front_door_test PRIVATE
  gcvla_serving gcvla_fake_model GTest::gtest_main GTest::gmock)
target_compile_definitions(openpi_front_door_test PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
gtest_discover_tests(openpi_front_door_test PROPERTIES TIMEOUT 120)

# The real binary (libtorch) with --openpi_listen.
if(GCVLA_WITH_TORCH)
  add_executable(openpi_process_test openpi_process_test.cc)
  target_link_libraries(openpi_process_test PRIVATE
    gcvla_openpi_codec Boost::headers GTest::gtest_main GTest::gmock)
  target_compile_definitions(openpi_process_test PRIVATE
    GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
    GCVLA_SERVER_BINARY="$<TARGET_FILE:gcvla_server>")
  add_dependencies(openpi_process_test gcvla_server)
  gtest_discover_tests(openpi_process_test PROPERTIES TIMEOUT 180)
endif()
