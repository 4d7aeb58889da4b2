# Torch-free package layer: safetensors, sha256, manifest, config.
add_library(gcvla_package
  model_config.cc
  act_types.cc
  package/sha256.cc
  package/safetensors.cc
  package/model_package.cc
)
target_link_libraries(gcvla_package PUBLIC
  absl::status absl::statusor absl::strings absl::str_format absl::span
  nlohmann_json::nlohmann_json OpenSSL::Crypto)

# The libtorch GC-VLA + GCRF modules and the PolicyModel behind its
# torch-free header.
add_library(gcvla_model
  allocator_tuning.cc
  nn/attention.cc
  nn/transformer_block.cc
  vlm.cc
  gc_head.cc
  geometry_reader.cc
  action_expert.cc
  gcrf.cc
  gcvla_policy.cc
  model_weights.cc
  policy_batch.cc
  policy_model.cc
  synthetic_observation.cc
)
target_link_libraries(gcvla_model PUBLIC gcvla_package ${TORCH_LIBRARIES}
  absl::flat_hash_set)
target_compile_options(gcvla_model PUBLIC ${TORCH_CXX_FLAGS})
target_precompile_headers(gcvla_model PRIVATE nn/torch_includes.h)

add_executable(gcvla-model gcvla_model_main.cc)
target_link_libraries(gcvla-model PRIVATE gcvla_model absl::flags absl::flags_parse)
