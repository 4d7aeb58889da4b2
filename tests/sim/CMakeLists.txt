# Tests of the MuJoCo world's C++ library (sim/mujoco), built with it
# (GCVLA_WITH_MUJOCO, the main tree).
# ctest -L sim runs this folder's tests (docs/TESTING.md).
if(TARGET gcvla_mujoco_world)
  set_property(DIRECTORY APPEND PROPERTY LABELS sim)
  add_executable(mujoco_world_test mujoco_world_test.cc)
  target_link_libraries(mujoco_world_test PRIVATE
    gcvla_mujoco_world GTest::gtest_main GTest::gmock)
  gtest_discover_tests(mujoco_world_test PROPERTIES TIMEOUT 120)
endif()
