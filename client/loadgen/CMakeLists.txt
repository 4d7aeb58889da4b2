# gcvla_loadgen: load generator library and binary; depends on proto/ and the
# client library only.
add_library(gcvla_loadgen_lib
  latency_summary.cc
  load_generator.cc
  open_loop_schedule.cc
  request_flags.cc
  result_json.cc
  stats_recorder.cc
  synthetic_frames.cc
)
target_link_libraries(gcvla_loadgen_lib PUBLIC
  gcvla_client_lib absl::status absl::statusor absl::strings
  absl::str_format absl::synchronization absl::time
  nlohmann_json::nlohmann_json)

add_executable(gcvla_loadgen gcvla_loadgen_main.cc)
target_link_libraries(gcvla_loadgen PRIVATE
  gcvla_loadgen_lib absl::flags absl::flags_parse absl::flags_usage)
