# Tests for scheduler/.
# ctest -L scheduler runs this folder's tests (docs/TESTING.md).
set_property(DIRECTORY APPEND PROPERTY LABELS scheduler)
add_executable(scheduler_test
  shared_batch_scheduler_test.cc
  shared_scheduler_fairness_test.cc
  usable_cores_test.cc
  batching_policy_test.cc
  fake_clock_test.cc
)
target_link_libraries(scheduler_test PRIVATE
  gcvla_scheduler gcvla_scheduler_testing GTest::gtest_main GTest::gmock)
gtest_discover_tests(scheduler_test PROPERTIES TIMEOUT 60)
