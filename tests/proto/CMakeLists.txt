# Tests for proto/: the enum value names every client and the server share.
# ctest -L proto runs this folder's tests (docs/TESTING.md).
set_property(DIRECTORY APPEND PROPERTY LABELS proto)
add_executable(enum_names_test enum_names_test.cc)
target_link_libraries(enum_names_test PRIVATE gcvla_proto GTest::gtest_main)
gtest_discover_tests(enum_names_test PROPERTIES TIMEOUT 60)
