# Owned by the scheduler work; torch-free and gRPC-free.
add_library(gcvla_scheduler
  batching_policy.cc
  clock.cc
  usable_cores.cc
)
target_link_libraries(gcvla_scheduler PUBLIC
  absl::base absl::memory absl::status absl::statusor absl::str_format
  absl::strings
  absl::synchronization absl::time Threads::Threads)

# FakeClock, for tests of the scheduler and its users (the fake runner is
# in tests/testing/).
add_library(gcvla_scheduler_testing
  testing/fake_clock.cc
)
target_link_libraries(gcvla_scheduler_testing PUBLIC gcvla_scheduler)
