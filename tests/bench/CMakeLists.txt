# Benchmarks (not part of ctest); see docs/BENCHMARKS.md.
add_executable(model_bench model_bench.cc)
target_link_libraries(model_bench PRIVATE gcvla_model benchmark::benchmark)
target_compile_definitions(model_bench PRIVATE GCVLA_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
