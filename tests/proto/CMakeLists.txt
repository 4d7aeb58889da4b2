# Tests for proto/: the enum value names every client and the server share.
add_executable(enum_names_test enum_names_test.cc)
target_link_libraries(enum_names_test PRIVATE gcvla_proto GTest::gtest_main)
gtest_discover_tests(enum_names_test PROPERTIES TIMEOUT 60 LABELS proto)
