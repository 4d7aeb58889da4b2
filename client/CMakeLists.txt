# C++ client library and the gcvla_client CLI; depends on proto/ only.
add_library(gcvla_client_lib
  act_stream.cc
  action_columns.cc
  channel_target.cc
  episode.cc
  gc_overlay.cc
  json_text.cc
  observation_builder.cc
  policy_client.cc
  response_json.cc
  retry_policy.cc
  rtc_flags.cc
  step_summary.cc
)
target_link_libraries(gcvla_client_lib PUBLIC
  gcvla_proto gRPC::grpc++
  absl::status absl::statusor absl::strings absl::str_format
  absl::synchronization absl::time
  opencv_core opencv_imgproc opencv_imgcodecs
  nlohmann_json::nlohmann_json)

add_executable(gcvla_client gcvla_client_main.cc)
target_link_libraries(gcvla_client PRIVATE
  gcvla_client_lib absl::flags absl::flags_parse absl::flags_usage)

# gcvla_loadgen (load generator); see client/loadgen/.
add_subdirectory(loadgen)

# The Python client's stub check tools; see client/python/.
add_subdirectory(python)
