# Tests for server/openpi/ (ctest -L openpi).
set_property(DIRECTORY APPEND PROPERTY LABELS openpi)

add_executable(openpi_codec_test openpi_codec_test.cc)
target_link_libraries(openpi_codec_test PRIVATE
  gcvla_openpi_codec gcvla_server_core GTest::gtest_main GTest::gmock)
target_compile_definitions(openpi_codec_test PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
gtest_discover_tests(openpi_codec_test)
