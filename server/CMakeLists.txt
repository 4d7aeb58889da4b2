# Torch-free request path: episode-state codec, image preprocessing, request
# validation, response encoding and ModelInfo. Needs no libtorch, so its tests
# build in seconds.
add_library(gcvla_server_core
  auth_tokens.cc
  episode_state_codec.cc
  episode_state_keys.cc
  image_preprocessor.cc
  log_text.cc
  request_decoder.cc
  response_encoder.cc
  model_info.cc
)
target_link_libraries(gcvla_server_core PUBLIC
  gcvla_proto gcvla_package ${OpenCV_LIBS} OpenSSL::Crypto
  absl::status absl::statusor absl::strings absl::str_format
  absl::flat_hash_map)
target_include_directories(gcvla_server_core PUBLIC ${OpenCV_INCLUDE_DIRS})

# openpi's websocket protocol, torch- and network-free parts: the strict
# msgpack reader, NumPy arrays, the mapping file, observation -> Observation
# and the answer maps (server/openpi/; the front door is in gcvla_serving).
add_library(gcvla_openpi_codec
  openpi/msgpack_reader.cc
  openpi/ndarray.cc
  openpi/observation_decoder.cc
  openpi/openpi_answer.cc
  openpi/openpi_mapping.cc
)
target_link_libraries(gcvla_openpi_codec PUBLIC
  gcvla_server_core gcvla_proto nlohmann_json::nlohmann_json
  absl::status absl::statusor absl::strings)
target_compile_definitions(gcvla_openpi_codec PUBLIC MSGPACK_NO_BOOST)

# ---- Service, scheduler wiring and main (below) ----------------------------

# The service over any PolicyModel (models/policy_model.h) and the metrics it
# exports (server_metrics.cc, on the generic gcvla_metrics library): no
# libtorch, so its tests run on a fake model. gcvla_server injects the
# libtorch one.
add_library(gcvla_serving
  episode_owners.cc
  grpc_transport.cc
  model_batching.cc
  model_lifecycle.cc
  model_maintenance.cc
  model_manager.cc
  model_metrics_publisher.cc
  model_router.cc
  model_table.cc
  model_repository.cc
  model_runner.cc
  outcome_admission.cc
  output_check.cc
  policy_server.cc
  policy_service.cc
  rollout_log.cc
  served_version.cc
  server_credentials.cc
  server_metrics.cc
  server_security.cc
  stall_watchdog.cc
  stream_idle_timer.cc
  transport_authenticator.cc
  openpi/openpi_front_door.cc
  openpi/openpi_http.cc
  openpi/openpi_session.cc
)
# The openpi front door: Boost.Beast/Asio (header-only) with OpenSSL for wss.
target_link_libraries(gcvla_serving PUBLIC
  gcvla_server_core gcvla_scheduler gcvla_metrics gcvla_openpi_codec
  Boost::headers OpenSSL::SSL Threads::Threads
  absl::flat_hash_map gRPC::grpc++ gRPC::grpc++_reflection)
target_compile_definitions(gcvla_serving PRIVATE
  GCVLA_VERSION="${PROJECT_VERSION}")

if(GCVLA_WITH_TORCH)
  add_executable(gcvla_server gcvla_server_main.cc)
  target_link_libraries(gcvla_server PRIVATE gcvla_serving gcvla_model
    absl::flags absl::flags_parse absl::log_severity)
endif()
