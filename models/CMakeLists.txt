# Torch-free package layer: safetensors, sha256, manifest, config, FLOPs per
# request, the ActInput/ActResult row types, the RTC weights and checks,
# and synthetic observations.
add_library(gcvla_package
  model_config.cc
  model_flops.cc
  act_types.cc
  precision.cc
  rtc.cc
  synthetic_observation.cc
  package/contained_file.cc
  package/json_depth.cc
  package/sha256.cc
  package/manifest.cc
  package/half_float.cc
  package/safetensors.cc
  package/model_package.cc
)
target_link_libraries(gcvla_package PUBLIC
  absl::status absl::statusor absl::strings absl::str_format absl::span
  nlohmann_json::nlohmann_json OpenSSL::Crypto)

if(NOT GCVLA_WITH_TORCH)
  return()
endif()

# The libtorch GC-VLA + GCRF modules, TorchPolicyModel (the PolicyModel of
# models/policy_model.h) and the embedded default model.
add_library(gcvla_model
  allocator_tuning.cc
  compute_threads.cc
  nn/attention.cc
  nn/fp32_matmul.cc
  nn/heads_layout.cc
  nn/linear.cc
  nn/onednn_attention.cc
  nn/onednn_matmul.cc
  nn/onednn_runtime.cc
  nn/transformer_block.cc
  vlm.cc
  gc_head.cc
  geometry_reader.cc
  action_expert.cc
  gcrf.cc
  gcvla_policy.cc
  model_weights.cc
  policy_batch.cc
  torch_policy_model.cc
  default_model.cc
)
# Debian's libdnnl (libdnnl-dev): the fp32 matmul path (OneDnnMatmul); the
# same libdnnl.so.2 that Debian's libtorch_cpu runs its bf16 matmuls on.
find_library(GCVLA_DNNL_LIBRARY dnnl REQUIRED)
target_link_libraries(gcvla_model PUBLIC gcvla_package ${TORCH_LIBRARIES}
  absl::flat_hash_set absl::flat_hash_map absl::synchronization
  ${GCVLA_DNNL_LIBRARY})
target_compile_options(gcvla_model PUBLIC ${TORCH_CXX_FLAGS})
target_precompile_headers(gcvla_model PRIVATE nn/torch_includes.h)

# The tiny config compiled in, for the embedded default model.
file(READ ${CMAKE_SOURCE_DIR}/models/configs/tiny.json GCVLA_TINY_CONFIG_JSON)
configure_file(embedded_tiny_config.h.in
  ${CMAKE_CURRENT_BINARY_DIR}/embedded_tiny_config.h @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS
  ${CMAKE_SOURCE_DIR}/models/configs/tiny.json)

add_executable(gcvla-model gcvla_model_main.cc)
target_link_libraries(gcvla-model PRIVATE gcvla_model absl::flags absl::flags_parse)
