# Benchmarks (not part of ctest); see docs/BENCHMARKS.md.
add_executable(model_bench model_bench.cc)
target_link_libraries(model_bench PRIVATE gcvla_model benchmark::benchmark)
target_compile_definitions(model_bench PRIVATE GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")

# PolicyModel::Act alone at batch 1..64, JSON: the baseline for gcvla_loadgen.
add_executable(inprocess_bench inprocess_bench.cc)
target_link_libraries(inprocess_bench PRIVATE
  gcvla_model absl::flags absl::flags_parse nlohmann_json::nlohmann_json)
target_compile_definitions(inprocess_bench PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")

# Where a served C = 1 request's time goes besides compute (issue #29):
# client-side call, door floors and protobuf codec times, JSON.
add_executable(served_overhead_bench served_overhead_bench.cc)
target_link_libraries(served_overhead_bench PRIVATE
  gcvla_proto gRPC::grpc++ absl::flags absl::flags_parse
  nlohmann_json::nlohmann_json)

# fp32 matmul kernels per shape class, OpenBLAS against oneDNN (issue #29).
add_executable(fp32_matmul_bench fp32_matmul_bench.cc)
find_package(OpenMP REQUIRED COMPONENTS CXX)
target_link_libraries(fp32_matmul_bench PRIVATE gcvla_model absl::flags
  absl::flags_parse nlohmann_json::nlohmann_json OpenMP::OpenMP_CXX)
target_compile_definitions(fp32_matmul_bench PRIVATE
  GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
